"""Capture guided-xfeat match inputs for 20 default-scene queries (for offline prototyping)."""
import os, pickle, numpy as np
from pathlib import Path
import pixviz.core.guided as g
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
sel = SelectConfig(strategy="guided", guided_features=os.environ.get("FEAT","xfeat"))
caps = []
orig = g._match_candidates
def spy(kept, cands, desc_FD, index, ratio, **kw):
    out = orig(kept, cands, desc_FD, index, ratio, **kw)
    caps.append(dict(kept=kept, cands=cands, desc=desc_FD, ratio=ratio, loc=kw.get("locality_K"), out=out))
    return out
g._match_candidates = spy
xyzs = []
orig_c = g.CandidateIndex.candidates
def spy_c(self, xyz, r):
    xyzs.append((np.asarray(xyz), r)); return orig_c(self, xyz, r)
g.CandidateIndex.candidates = spy_c
for n in scene.test_names[:20]:
    loc.localize(n, sel, PnPConfig())
index = loc.candidates(sel)
for c, (x, r) in zip(caps, xyzs):
    c["xyz"], c["radius"] = x, r
pickle.dump(dict(caps=caps, map=index.map), open("/tmp/pv/s25/caps_"+os.environ.get("FEAT","xfeat")+".pkl", "wb"))
print(len(caps), "radius", xyzs[0][1], "kept", [len(c["kept"]) for c in caps][:5],
      "pairs", np.median([sum(map(len, c["cands"])) for c in caps]), "points", len(index.xyz_P3))
