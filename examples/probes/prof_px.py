"""Profile the bench's pixselect 'query alone' (aligned)."""
import cProfile, pstats, sys, time, os
import numpy as np
from pathlib import Path
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.core.result import QueryGT
from pixviz.core.localizer import localize_prediction
from pixviz.core.inference import predict
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
names = scene.test_names[:int(sys.argv[1])]
sel, pnp = SelectConfig(), PnPConfig()
loc.localize(names[0], sel, pnp)
for i in loc.train_images.names: loc.train_images.gray(i)
pr = cProfile.Profile(); ts = []
for n in names:
    cam = scene.camera(n)
    pr.enable(); t0 = time.perf_counter()
    rgb = scene.load_rgb(n)
    first = localize_prediction(predict(loc.model, rgb, device=loc.device), cam, sel, pnp)
    if first.pose is not None:
        loc.cells_aligned(n, sel, pnp, first, gt=QueryGT(rgb_HW3=rgb))
    ts.append((time.perf_counter() - t0) * 1e3); pr.disable()
print("median ms", np.median(ts))
pstats.Stats(pr).sort_stats(os.environ.get("SORT", "tottime")).print_stats(int(os.environ.get("N", 30)))
if os.environ.get("CALLERS"):
    pstats.Stats(pr).print_callers(os.environ["CALLERS"])
