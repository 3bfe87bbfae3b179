import os, time, pickle, numpy as np, cProfile, pstats
from pathlib import Path
import pixviz.core.patch_align as pa
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
from pixviz.core.selection import SelectConfig
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
caps = pickle.load(open("/tmp/pv/s25/caps_align.pkl", "rb"))
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
sel = SelectConfig(strategy="guided", guided_features="xfeat")
obs = loc._observations(loc.xfeat_height(sel))
for i in obs.train.names: obs.train.gray(i)
pr = cProfile.Profile()
for c in caps * 3:
    gray, cam, pose, uv, xyz, pids = c
    pr.enable(); obs.align(gray, cam, pose, uv, xyz, np.asarray(pids)); pr.disable()
pstats.Stats(pr).sort_stats("tottime").print_stats(22)
