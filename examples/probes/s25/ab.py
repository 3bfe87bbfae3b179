"""A/B in one process, alternating per query: candidate_pairs lists (A) vs sparse_distance_matrix (B)."""
import os, time, itertools, numpy as np
from pathlib import Path
import pixviz.core.guided as g
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
sel = SelectConfig(strategy="guided", guided_features="xfeat")
new = g.CandidateIndex.candidate_pairs
def old(self, xyz_N3, radius):
    lists = self.candidates(xyz_N3, radius)
    n_N = np.fromiter(map(len, lists), np.int64, count=len(lists))
    return n_N, np.fromiter(itertools.chain.from_iterable(lists), np.int64, count=int(n_N.sum()))
V = {"lists": old, "sdm": new}
names = scene.test_names[:40]
loc.localize(names[0], sel, PnPConfig())
rows = {k: [] for k in V}
for n in names:
    for k, f in V.items():
        g.CandidateIndex.candidate_pairs = f
        loc.clear_caches(); rows[k].append(loc.localize(n, sel, PnPConfig()))
for k, rs in rows.items():
    print(k, {s: round(float(np.median([r.timings.get(s, 0) for r in rs])), 1) for s in ("network", "candidates", "match", "align", "total")},
          "t", np.median([r.t_err for r in rs]))
