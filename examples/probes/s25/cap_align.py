import os, time, pickle, numpy as np
from pathlib import Path
import pixviz.core.patch_align as pa
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
sel = SelectConfig(strategy="guided", guided_features="xfeat")
caps = []
orig = pa.MapObservations.align
def spy(self, *a):
    caps.append(a); return orig(self, *a)
pa.MapObservations.align = spy
for n in scene.test_names[:20]:
    loc.localize(n, sel, PnPConfig())
obs = loc._observations(loc.xfeat_height(sel))
for i in obs.train.names: obs.train.gray(i)
def t(f, n=5):
    f(); ts = []
    for _ in range(n):
        t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts))
tot = dict(all=0, nearest=0, warp=0, ncc=0, refine=0, n=0)
for gray, cam, pose, uv, xyz, pids in caps:
    tot["all"] += t(lambda: orig(obs, gray, cam, pose, uv, xyz, pids))
    ref = obs.nearest(np.asarray(pids), pose.center)
    tot["nearest"] += t(lambda: obs.nearest(np.asarray(pids), pose.center))
    k = np.flatnonzero(ref >= 0)
    args = (obs.train, obs.image_ids_M[ref[k]], obs.uv_M2[ref[k]], xyz[k], cam, pose, obs.conf.half)
    tot["warp"] += t(lambda: pa.warp_patches(*args))
    patches, _, valid = pa.warp_patches(*args)
    tot["ncc"] += t(lambda: pa.ncc_peaks(gray, uv[k], patches, obs.conf.search))
    off, peak = pa.ncc_peaks(gray, uv[k], patches, obs.conf.search)
    ok = valid & (peak >= 0.7)
    tot["refine"] += t(lambda: pa.refine(gray, uv[k][ok] + off[ok], patches[ok]))
    tot["n"] += len(k)
print({a: round(b / len(caps), 2) for a, b in tot.items()}, "images/query", np.mean([len(np.unique(obs.image_ids_M[obs.nearest(np.asarray(c[5]), c[2].center)])) for c in caps]))
pickle.dump(caps, open("/tmp/pv/s25/caps_align.pkl", "wb"))
