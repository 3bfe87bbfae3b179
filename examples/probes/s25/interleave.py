import os, numpy as np, torch
from pathlib import Path
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
gx = SelectConfig(strategy="guided", guided_features="xfeat"); sift = SelectConfig(strategy="sift")
px = SelectConfig()
names = scene.test_names[:12]
for s in (sift, gx, px): loc.localize(names[0], s, PnPConfig())
loc.train_images.load_all()
mode = os.environ.get("MODE", "sift")
net = {"gx": [], "px": []}; th = []
for n in names:
    if mode == "sift":
        loc.clear_caches(); loc.localize(n, sift, PnPConfig())
    loc.clear_caches(); r = loc.localize(n, gx, PnPConfig()); net["gx"].append(r.timings["network"]); th.append(torch.get_num_threads())
    loc.clear_caches(); r = loc.localize(n, px, PnPConfig()); net["px"].append(r.timings["network"])
print(mode, {k: round(float(np.median(v)), 1) for k, v in net.items()}, "threads", set(th))
