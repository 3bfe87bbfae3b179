"""pixselect on the default scene's 100 test queries with the cells searched in V train views (V from argv): the
median error and the median ms of a query as the bench times it (decode, network, select, PnP, align, PnP)."""
import sys, os, time, json
import numpy as np
from pathlib import Path
import pixviz.core.cell_align as ca
V = int(sys.argv[1])
_orig = ca.align_cells
def patched(train, gray, camera, pose, uv, xyz, conf=ca.CellAlignConfig(views=V)):
    return _orig(train, gray, camera, pose, uv, xyz, conf)
import pixviz.core.localizer as L
L.align_cells = patched
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.core.result import QueryGT
from pixviz.core.localizer import localize_prediction
from pixviz.core.inference import predict
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
sel, pnp = SelectConfig(), PnPConfig()
names = scene.test_names
loc.localize(names[0], sel, pnp)
for i in loc.train_images.names: loc.train_images.gray(i)
errs, ts = {}, []
for n in names:
    cam = scene.camera(n)
    t0 = time.perf_counter()
    rgb = scene.load_rgb(n)
    first = localize_prediction(predict(loc.model, rgb, device=loc.device), cam, sel, pnp)
    if first.pose is not None:
        loc.cells_aligned(n, sel, pnp, first, gt=QueryGT(rgb_HW3=rgb))
    ts.append((time.perf_counter() - t0) * 1e3)
loc.clear_caches()
for n in names:
    errs[n] = loc.localize(n, sel, pnp).t_err
json.dump(errs, open(f"/tmp/pv/s24/views{V}.json", "w"))
e = np.array(list(errs.values()))
print(f"views {V}: median t {np.median(e):.4f} m, 50cm {np.mean(e < 0.5):.0%}, query ms median {np.median(ts):.1f} "
      f"({1000 / np.median(ts):.1f}/s)")
