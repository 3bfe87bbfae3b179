"""Profile guided xfeat queries (default scene, shipped ckpt)."""
import cProfile, pstats, sys, time, os
import numpy as np
from pathlib import Path
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
names = scene.test_names[:int(sys.argv[1]) if len(sys.argv) > 1 else 20]
kw = dict(a.split("=") for a in sys.argv[2:] if "=" in a)
kw = {k: (float(v) if v.replace('.', '').isdigit() else v) for k, v in kw.items()}
sel = SelectConfig(strategy="guided", guided_features="xfeat", **kw); pnp = PnPConfig()
loc.localize(names[0], sel, pnp)
for i in loc.train_images.names: loc.train_images.gray(i)
pr = cProfile.Profile()
rs = []
t0 = time.perf_counter()
for n in names:
    loc.clear_caches()
    pr.enable(); r = loc.localize(n, sel, pnp); pr.disable(); rs.append(r)
print("wall/query ms", (time.perf_counter() - t0) * 1e3 / len(names))
print("median t", np.median([r.t_err for r in rs]))
st = sorted({k for r in rs for k in r.timings})
print({k: round(float(np.median([r.timings.get(k, 0) for r in rs])), 1) for k in st})
if "noprof" not in sys.argv:
    pstats.Stats(pr).sort_stats(os.environ.get("SORT", "tottime")).print_stats(int(os.environ.get("N", 25)))
if os.environ.get("CALLERS"):
    pstats.Stats(pr).print_callers(os.environ["CALLERS"])
