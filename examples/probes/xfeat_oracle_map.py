"""Probe: does the XFeat map's 3D precision or the query keypoints' limit `xfeat`/`guided` (default scene)?

Builds the XFeat map (as `pixviz.core.feature_map.build`), then localizes the test queries against it twice: with
its triangulated points, and with each point moved to the median of its observations back-projected with the GT
depth ("oracle map"). Usage: python examples/probes/xfeat_oracle_map.py SCENE CKPT OUT.npz [EVERY]
"""
import sys, time
from pathlib import Path
import numpy as np
from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.selection import SelectConfig
from pixviz.core.pnp import PnPConfig
from pixviz.core.sift import MapMatcher, SiftMap
from pixviz.core import feature_map
from pixviz.core.strategies import pnp_for
from pixviz.data.scene import load_scene
from pixviz.data.geometry import unproject, project

scene = load_scene(sys.argv[1]); model = load_checkpoint(sys.argv[2])[0]
out = Path(sys.argv[3]); every = int(sys.argv[4]) if len(sys.argv) > 4 else 1
loc = Localizer(scene, model, feature_maps=None)
ext = loc.xfeat_extractor(loc.xfeat_height(SelectConfig(strategy="xfeat")))
if out.is_file():
    z = np.load(out); desc, pids, xyz, oxyz = z["desc"], z["pids"], z["xyz"], z["oxyz"]
else:
    t0 = time.time(); fmap, tri = feature_map.build(scene, ext); print("build", time.time() - t0, flush=True)
    oracle = {}; depths = {}
    for pid, p in tri.points3D.items():
        pts = []
        for el in p.track.elements:
            img = tri.images[el.image_id]; uv = np.asarray(img.points2D[el.point2D_idx].xy)[None]
            if img.name not in depths: depths[img.name] = scene.depth(img.name)
            d = depths[img.name]; x, y = int(uv[0, 0]), int(uv[0, 1])
            if 0 <= y < d.shape[0] and 0 <= x < d.shape[1] and np.isfinite(d[y, x]) and d[y, x] > 0:
                pts.append(unproject(scene.camera(img.name), scene.pose(img.name), uv, np.array([d[y, x]]))[0])
        oracle[pid] = np.median(pts, 0) if pts else p.xyz
    desc = fmap.descriptors_MD.astype(np.float16).astype(np.float32); pids = fmap.point_ids_M; xyz = fmap.xyz_M3
    oxyz = np.array([oracle[int(i)] for i in pids])
    np.savez(out, desc=desc, pids=pids, xyz=xyz, oxyz=oxyz)
err = np.linalg.norm(xyz - oxyz, axis=1)
_, first = np.unique(pids, return_index=True)
print(f"map points {len(first)}, error to oracle median/p75/p90 {np.percentile(err[first], [50, 75, 90]).round(3)}")
names = scene.test_names[::every]
sets = sys.argv[5].split(",") if len(sys.argv) > 5 else ["xfeat", "guided_noheat", "guided"]
for label, pts in (("triangulated", xyz), ("oracle", oxyz)):
    loc._xfeat_matchers.clear(); loc._candidates.clear()
    loc._xfeat_matchers[ext.height] = MapMatcher(SiftMap(desc, pids, pts))
    for s in sets:
        sel = SelectConfig(strategy=s, guided_features="xfeat")
        pnp = pnp_for(s, PnPConfig())
        t, res = [], []
        for n in names:
            r = loc.localize(n, sel, pnp)
            t.append(r.t_err if r.ok else np.inf)
            gt = loc.ground_truth(n).pose
            if r.ok and r.inlier_mask_N is not None and r.inlier_mask_N.sum():
                uv, _ = project(scene.camera(n), gt, r.xyz_N3[r.inlier_mask_N])
                res.append(np.median(np.linalg.norm(uv - r.uv_N2[r.inlier_mask_N], axis=1)))
        print(f"{label:12s} {s:14s} median t {np.median(t)*100:.2f} cm  inlier reproj under GT {np.median(res):.2f} px", flush=True)
