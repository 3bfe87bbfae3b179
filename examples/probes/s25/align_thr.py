import os, time, pickle, numpy as np
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
import pixviz.core.patch_align as pa
from pixviz.data.scene import load_scene
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
caps = pickle.load(open("/tmp/pv/s25/caps_align.pkl", "rb"))
from pixviz.core.feature_map import load_or_build
from pixviz.runs.localize_split import open_localizer
from pixviz.core.selection import SelectConfig
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
sel = SelectConfig(strategy="guided", guided_features="xfeat")
obs = loc._observations(loc.xfeat_height(sel))
for i in obs.train.names: obs.train.gray(i)
pool = ThreadPoolExecutor(2)
def half_align(gray, cam, pose, uv, xyz, pids, sl):
    return obs.align(gray, cam, pose, uv[sl], xyz[sl], pids[sl])
def threaded(gray, cam, pose, uv, xyz, pids):
    n = len(uv); m = n // 2
    a, b = pool.map(lambda sl: half_align(gray, cam, pose, uv, xyz, pids, sl), (slice(0, m), slice(m, n)))
    return np.vstack([a, b])
def t(f, k=7):
    f(); ts = []
    for _ in range(k):
        t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts))
a = b = 0; same = 0
for c in caps:
    gray, cam, pose, uv, xyz, pids = c
    pids = np.asarray(pids)
    a += t(lambda: obs.align(gray, cam, pose, uv, xyz, pids))
    b += t(lambda: threaded(gray, cam, pose, uv, xyz, pids))
    same += np.allclose(obs.align(gray, cam, pose, uv, xyz, pids), threaded(gray, cam, pose, uv, xyz, pids), atol=0, rtol=0)
print("single", a / len(caps), "two threads", b / len(caps), "same", same)
