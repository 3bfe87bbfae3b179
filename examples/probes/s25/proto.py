import pickle, time, itertools, numpy as np
from scipy.spatial import cKDTree
import pixviz.core.guided as g
d = pickle.load(open(__import__("os").environ.get("CAPS", "/tmp/pv/s25/caps.pkl"), "rb"))
index = g.CandidateIndex(d["map"], "mean")
def t(f, n=5):
    f(); ts = []
    for _ in range(n):
        t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts))
def pairs_lists(xyz, r, workers=1):
    c = index.tree.query_ball_point(xyz, r=r, return_sorted=False, workers=workers)
    n = np.fromiter(map(len, c), np.int64, count=len(c))
    return n, np.fromiter(itertools.chain.from_iterable(c), np.int64, count=int(n.sum()))
def pairs_sdm(xyz, r):
    qt = cKDTree(xyz)
    s = qt.sparse_distance_matrix(index.tree, r, output_type="ndarray")
    o = np.argsort(s["i"], kind="stable")
    return np.bincount(s["i"], minlength=len(xyz)), s["j"][o]

def match_flat(kept, n_K, pts, desc_FD, ratio):
    """one descriptor per point: all pairs at once"""
    b = index.map.descriptors_MD
    kp = np.repeat(np.arange(len(kept)), n_K)
    a = desc_FD[kept].astype(np.float32)
    diff = a[kp] - b[pts]
    dist = np.sqrt(np.einsum("pd,pd->p", diff, diff))
    has = n_K > 0
    starts = np.cumsum(n_K) - n_K
    s = starts[has]
    d1 = np.minimum.reduceat(dist, s)
    seg = kp  # pairs are grouped by keypoint
    rep = np.repeat(d1, n_K[has])
    at = np.flatnonzero(dist == rep)
    first = at[np.r_[True, np.diff(kp[at]) > 0]]
    dist2 = dist.copy(); dist2[first] = np.inf
    d2 = np.minimum.reduceat(dist2, s)
    d2 = np.where(n_K[has] > 1, d2, np.inf)
    ok, score = g._ratio_test(d1, d2, ratio)
    return kept[has][ok].astype(np.int64), pts[first][ok], score

tot = {"old_kd": 0, "kd1": 0, "kd2": 0, "sdm": 0, "old_match": 0, "flat": 0}
same = 0
for c in d["caps"]:
    xyz, r, kept, desc = c["xyz"], c["radius"], c["kept"], c["desc"]
    tot["old_kd"] += t(lambda: index.candidates(xyz, r))
    tot["kd1"] += t(lambda: pairs_lists(xyz, r))
    tot["kd2"] += t(lambda: pairs_lists(xyz, r, 2))
    tot["sdm"] += t(lambda: pairs_sdm(xyz, r))
    cands = index.candidates(xyz, r)
    tot["old_match"] += t(lambda: g._match_candidates(kept, cands, desc, index, c["ratio"], locality_K=c["loc"]))
    n_K, pts = pairs_lists(xyz, r)
    tot["flat"] += t(lambda: match_flat(kept, n_K, pts, desc, c["ratio"]))
    want = g._match_candidates(kept, cands, desc, index, c["ratio"], locality_K=c["loc"])
    got = match_flat(kept, n_K, pts, desc, c["ratio"])
    # old returns obs rows; with mean, obs row == point row
    o = np.argsort(got[0]); w = np.argsort(want[0])
    same += np.array_equal(got[0][o], want[0][w]) and np.array_equal(got[1][o], want[1][w]) and np.allclose(got[2][o], want[2][w], atol=1e-5)
print({k: round(v / len(d["caps"]), 2) for k, v in tot.items()}, "same", same, "of", len(d["caps"]))
diffs = []
for c in d["caps"]:
    xyz, r, kept, desc = c["xyz"], c["radius"], c["kept"], c["desc"]
    want = g._match_candidates(kept, index.candidates(xyz, r), desc, index, c["ratio"], locality_K=c["loc"])
    n_K, pts = pairs_lists(xyz, r)
    got = match_flat(kept, n_K, pts, desc, c["ratio"])
    a = set(zip(want[0].tolist(), want[1].tolist())); b = set(zip(got[0].tolist(), got[1].tolist()))
    diffs.append((len(a), len(a - b), len(b - a)))
print("matches, only old, only new:", diffs[:8])
