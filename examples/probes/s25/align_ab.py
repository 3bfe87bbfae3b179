import os, time, pickle, dataclasses, numpy as np
from pathlib import Path
import pixviz.core.patch_align as pa
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
from pixviz.core.selection import SelectConfig
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
caps = pickle.load(open("/tmp/pv/s25/caps_align.pkl", "rb"))
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
obs = loc._observations(loc.xfeat_height(SelectConfig(strategy="guided", guided_features="xfeat")))
for i in obs.train.names: obs.train.gray(i)
base = obs.conf
orig_refine = pa.refine
V = {"base": (base, 3), "gn2": (base, 2), "half5": (dataclasses.replace(base, half=5), 3),
     "half5gn2": (dataclasses.replace(base, half=5), 2), "half6": (dataclasses.replace(base, half=6), 3)}
tot = {v: [] for v in V}
for rep in range(5):
    for v, (conf, it) in V.items():
        obs.conf = conf
        pa.refine = lambda *a, it=it, **k: orig_refine(*a, iterations=it)
        t0 = time.perf_counter()
        for gray, cam, pose, uv, xyz, pids in caps:
            obs.align(gray, cam, pose, uv, xyz, np.asarray(pids))
        tot[v].append((time.perf_counter() - t0) * 1e3 / len(caps))
print({v: round(float(np.median(x)), 2) for v, x in tot.items()})
