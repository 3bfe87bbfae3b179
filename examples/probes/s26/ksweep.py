"""guided xfeat: kept-keypoint cap / threshold sweep, one process, network outputs cached (post-network stage ms)."""
import os, sys, numpy as np, dataclasses
from pathlib import Path
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
from pixviz.core.localizer import GUIDED_COUNTS
scene = load_scene(Path(os.environ.get("SCENE", os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0"))))
loc = open_localizer(scene, Path(os.environ.get("CKPT", "examples/pixselect_default_cpu.pt")), device="cpu")
base = SelectConfig(strategy="guided", guided_features="xfeat", **({"sift_max_size": 640} if "hd" in str(scene.root) else {}))
names = scene.test_names[:int(os.environ.get("NQ", 100))]
pnp = PnPConfig()
variants = [dict(zip(("guided_max_kps", "guided_threshold"), map(float, v.split(":")))) for v in sys.argv[1:]]
stages = ("keypoints", "filter", "candidates", "match", "align", "pnp")
for rnd in range(2):
    for v in variants:
        sel = dataclasses.replace(base, guided_max_kps=int(v["guided_max_kps"]), guided_threshold=v["guided_threshold"])
        rs = [loc.localize(n, sel, pnp) for n in names]
        for n in names: loc.forget(n, sel, pnp)
        t = np.median([r.t_err if r.t_err is not None else np.inf for r in rs])
        kept = np.median([r.diagnostics[GUIDED_COUNTS]["kept"] for r in rs if GUIDED_COUNTS in r.diagnostics])
        ms = {s: np.median([r.timings.get(s, 0) for r in rs]) for s in stages}
        post = np.median([sum(r.timings.get(s, 0) for s in stages) for r in rs])
        print(f"r{rnd} K {int(v['guided_max_kps'])} T {v['guided_threshold']}: t {t*100:.3f} cm kept {kept:.0f} "
              f"post {post:.1f} ms ({', '.join(f'{s} {x:.1f}' for s, x in ms.items())}) failed {sum(not r.ok for r in rs)}", flush=True)
