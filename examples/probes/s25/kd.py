import pickle, time, numpy as np
from scipy.spatial import cKDTree, KDTree
import pixviz.core.guided as g
d = pickle.load(open("/tmp/pv/s25/caps.pkl", "rb"))
index = g.CandidateIndex(d["map"], "mean")
P = index.xyz_P3
def t(f, n=5):
    f(); ts = []
    for _ in range(n):
        t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts))
for kw in ({}, {"leafsize": 4}, {"leafsize": 32}, {"leafsize": 64}, {"balanced_tree": False}, {"compact_nodes": False, "balanced_tree": False}):
    tr = cKDTree(P, **kw)
    tot = sum(t(lambda: tr.query_ball_point(c["xyz"], r=c["radius"], return_sorted=False)) for c in d["caps"])
    print(kw, round(tot / 20, 2))
# sorted query points by locality
tr = cKDTree(P)
tot = 0
for c in d["caps"]:
    o = np.lexsort(np.round(c["xyz"] / c["radius"]).T)
    x = c["xyz"][o]
    tot += t(lambda: tr.query_ball_point(x, r=c["radius"], return_sorted=False))
print("sorted queries", round(tot / 20, 2))
tot = 0
for c in d["caps"]:
    tot += t(lambda: tr.query_ball_point(c["xyz"], r=c["radius"], return_length=True))
print("length only", round(tot / 20, 2))
