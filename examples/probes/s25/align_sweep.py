"""Alignment settings, guided xfeat, default scene (or SCENE/CKPT env), one process: median t, align ms."""
import os, sys, time, dataclasses, numpy as np
from pathlib import Path
import pixviz.core.patch_align as pa
import pixviz.core.localizer as L
from pixviz.core.pnp import PnPConfig, solve
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
from pixviz.core.strategies import pnp_for
scene = load_scene(Path(os.environ.get("SCENE", os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0"))))
loc = open_localizer(scene, Path(os.environ.get("CKPT", "examples/pixselect_default_cpu.pt")), device="cpu")
sel = SelectConfig(strategy="guided", guided_features="xfeat", **({"sift_max_size": 640} if "hd" in str(scene.root) else {}))
names = scene.test_names[:int(os.environ.get("NQ", 100))]
pnp = PnPConfig()
loc.localize(names[0], sel, pnp)
obs = loc._observations(loc.xfeat_height(sel))
for i in obs.train.names: obs.train.gray(i)
base_conf = obs.conf
orig_aligned = L.Localizer._aligned
def inliers_only(self, name, sel, pnp, m):
    t0 = time.perf_counter()
    first = solve(m.uv_N2, m.xyz_N3, self.scene.camera(name), pnp_for(sel.strategy, pnp))
    if first.pose is None:
        return m.uv_N2, (time.perf_counter() - t0) * 1e3
    uv = np.array(m.uv_N2, np.float64, copy=True)
    k = first.inlier_mask
    uv[k] = self._observations(self.xfeat_height(sel)).align(self._query_gray(name), self.scene.camera(name), first.pose,
                                                             m.uv_N2[k], m.xyz_N3[k], m.point_ids_N[k])
    return uv, (time.perf_counter() - t0) * 1e3
orig_refine = pa.refine
variants = {
    "base": {},
    "search2": {"conf": dataclasses.replace(base_conf, search=2)},
    "half5": {"conf": dataclasses.replace(base_conf, half=5)},
    "half6": {"conf": dataclasses.replace(base_conf, half=6)},
    "half4": {"conf": dataclasses.replace(base_conf, half=4)},
    "half3": {"conf": dataclasses.replace(base_conf, half=3)},
    "gn2": {"refine": lambda *a, **k: orig_refine(*a, iterations=2)},
    "inliers": {"aligned": inliers_only},
}
pick = sys.argv[1:] or list(variants)
rows = {}
for rnd in range(2):
    for v in pick:
        cfg = variants[v]
        obs.conf = cfg.get("conf", base_conf)
        pa.refine = cfg.get("refine", orig_refine)
        L.Localizer._aligned = cfg.get("aligned", orig_aligned)
        rs = []
        for n in names:
            loc.clear_caches()
            rs.append(loc.localize(n, sel, pnp))
        rows.setdefault(v, []).append((np.median([r.t_err for r in rs]), np.median([r.timings.get("align", 0) for r in rs]),
                                       np.median([r.timings["total"] for r in rs]), sum(not r.ok for r in rs)))
for v, rr in rows.items():
    print(f"{v:10s} t {rr[0][0]*100:.3f} cm  align {rr[0][1]:.1f}/{rr[1][1]:.1f} ms  total {rr[0][2]:.1f}/{rr[1][2]:.1f}  failed {rr[0][3]}")
