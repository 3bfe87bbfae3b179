import os, sys, numpy as np, torch, time
from pathlib import Path
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
scene = load_scene(Path(os.path.expanduser(os.environ.get("SCENE", "~/.cache/pixviz/scenes/synth-default-seed0"))))
ck = Path(os.environ.get("CKPT", "examples/pixselect_default_cpu.pt"))
L = {"eager": open_localizer(scene, ck, device="cpu"), "compiled": open_localizer(scene, ck, device="cpu", compile=True)}
sel = SelectConfig(strategy=os.environ.get("STRAT", "guided"), guided_features="xfeat")
pnp = PnPConfig()
names = scene.test_names[:int(os.environ.get("NQ", 40))]
for l in L.values(): l.localize(names[0], sel, pnp); l.train_images.load_all(desc="x")
res = {k: [] for k in L}
for i, n in enumerate(names):
    for k in (list(L) if i % 2 else list(L)[::-1]):
        L[k].clear_caches(); res[k].append(L[k].localize(n, sel, pnp))
for k, rs in res.items():
    print(k, "t", round(float(np.median([r.t_err for r in rs])) * 100, 3), "cm", {s: round(float(np.median([r.timings.get(s, 0) for r in rs])), 1) for s in ("network", "candidates", "match", "align", "total")})
