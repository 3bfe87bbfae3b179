import os, time, numpy as np
from pathlib import Path
import pixviz.core.guided as g
import pixviz.core.prediction as P
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
sel = SelectConfig(strategy="guided", guided_features="xfeat")
acc = {}
def wrap(obj, name):
    f = getattr(obj, name)
    def w(*a, **k):
        t0 = time.perf_counter(); r = f(*a, **k); acc[name] = acc.get(name, 0) + (time.perf_counter() - t0) * 1e3; return r
    setattr(obj, name, w)
wrap(P.Prediction, "coords_at"); wrap(g.CandidateIndex, "candidate_pairs"); wrap(g.CandidateIndex, "candidates"); wrap(g, "cell_of")
names = scene.test_names[:20]
loc.localize(names[0], sel, PnPConfig()); acc.clear()
rs = []
for n in names:
    loc.clear_caches(); rs.append(loc.localize(n, sel, PnPConfig()))
print({k: round(v / len(names), 2) for k, v in acc.items()}, "candidates stage", np.median([r.timings["candidates"] for r in rs]))
from scipy.spatial import cKDTree
def pairs_sdm(self, xyz_N3, radius):
    xyz = np.asarray(xyz_N3, np.float64)
    if not len(xyz):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    s = cKDTree(xyz).sparse_distance_matrix(self.tree, float(radius), output_type="ndarray")
    o = np.argsort(s["i"], kind="stable")
    return np.bincount(s["i"], minlength=len(xyz)).astype(np.int64), s["j"][o].astype(np.int64)
g.CandidateIndex.candidate_pairs = pairs_sdm
wrap(g.CandidateIndex, "candidate_pairs")
acc.clear(); rs2 = []
for n in names:
    loc.clear_caches(); rs2.append(loc.localize(n, sel, PnPConfig()))
print("sdm", {k: round(v / len(names), 2) for k, v in acc.items()}, "candidates stage", np.median([r.timings["candidates"] for r in rs2]),
      "same t", np.allclose([r.t_err for r in rs], [r.t_err for r in rs2]))
import gc
acc.clear(); gc.disable()
for n in names:
    loc.clear_caches(); loc.localize(n, sel, PnPConfig())
gc.enable()
print("sdm no gc", {k: round(v / len(names), 2) for k, v in acc.items()})
