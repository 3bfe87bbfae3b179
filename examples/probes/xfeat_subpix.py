"""Probe: XFeat keypoints (map and query) refined by OpenCV's cornerSubPix; default scene.

Usage: python examples/probes/xfeat_subpix.py SCENE CKPT OUT.npz WIN MAXMOVE [EVERY] [SETS]
Builds the XFeat map with refined keypoints (cached in OUT.npz with the GT-depth oracle points), then localizes every
EVERY-th test query with refined query keypoints against it (triangulated and oracle points).
"""
import sys, time
from pathlib import Path
import cv2
import numpy as np
import pixviz.core.xfeat as xf
from pixviz.core import feature_map
from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.core.sift import MapMatcher, SiftMap
from pixviz.core.strategies import pnp_for
from pixviz.data.geometry import project, unproject
from pixviz.data.scene import load_scene

scene = load_scene(sys.argv[1]); model = load_checkpoint(sys.argv[2])[0]
out = Path(sys.argv[3]); win = int(sys.argv[4]); maxmove = float(sys.argv[5])
every = int(sys.argv[6]) if len(sys.argv) > 6 else 2
sets = sys.argv[7].split(",") if len(sys.argv) > 7 else ["xfeat", "guided_noheat", "guided"]
CUR = {"rgb": None}
orig_detect, orig_maps = xf.detect, xf.XFeatExtractor.maps
moves = []

def refine(rgb, uv):
    if win <= 0 or not len(uv):
        return uv
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    p = (uv - 0.5).astype(np.float32).reshape(-1, 1, 2).copy()
    q = cv2.cornerSubPix(gray, p.copy(), (win, win), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 20, 0.01)).reshape(-1, 2)
    d = np.linalg.norm(q - p.reshape(-1, 2), axis=1)
    moves.append(d)
    keep = d <= maxmove
    uv2 = uv.copy(); uv2[keep] = q[keep] + 0.5
    return uv2

def detect(maps, **kw):
    f = orig_detect(maps, **kw)
    uv = refine(CUR["rgb"], f.uv_F2)
    return xf.Features(uv, xf.descriptors_at(maps, uv), f.score_F, f.ms)

def maps(self, rgb):
    CUR["rgb"] = rgb
    return orig_maps(self, rgb)

xf.detect = detect; feature_map.detect = detect; xf.XFeatExtractor.maps = maps
loc = Localizer(scene, model, feature_maps=None)
ext = loc.xfeat_extractor(loc.xfeat_height(SelectConfig(strategy="xfeat")))
if out.is_file():
    z = np.load(out); desc, pids, xyz, oxyz = z["desc"], z["pids"], z["xyz"], z["oxyz"]
else:
    t0 = time.time(); fmap, tri = feature_map.build(scene, ext); print("build", round(time.time() - t0), flush=True)
    mv = np.concatenate(moves); print("map keypoint moves median/p90", np.percentile(mv, [50, 90]).round(3),
                                     "kept", (mv <= maxmove).mean().round(3), flush=True)
    oracle, depths = {}, {}
    for pid, p in tri.points3D.items():
        pts = []
        for el in p.track.elements:
            img = tri.images[el.image_id]; uv = np.asarray(img.points2D[el.point2D_idx].xy)[None]
            if img.name not in depths:
                depths[img.name] = scene.depth(img.name)
            d = depths[img.name]; x, y = int(uv[0, 0]), int(uv[0, 1])
            if 0 <= y < d.shape[0] and 0 <= x < d.shape[1] and np.isfinite(d[y, x]) and d[y, x] > 0:
                pts.append(unproject(scene.camera(img.name), scene.pose(img.name), uv, np.array([d[y, x]]))[0])
        oracle[pid] = np.median(pts, 0) if pts else p.xyz
    desc = fmap.descriptors_MD.astype(np.float16).astype(np.float32); pids = fmap.point_ids_M; xyz = fmap.xyz_M3
    oxyz = np.array([oracle[int(i)] for i in pids])
    np.savez(out, desc=desc, pids=pids, xyz=xyz, oxyz=oxyz)
err = np.linalg.norm(xyz - oxyz, axis=1)
_, first = np.unique(pids, return_index=True)
print(f"map points {len(first)}, obs {len(pids)}, error to oracle median/p75/p90 {np.percentile(err[first], [50, 75, 90]).round(3)}", flush=True)
names = scene.test_names[::every]
for label, pts in (("triangulated", xyz), ("oracle", oxyz)):
    loc._xfeat_matchers.clear(); loc._candidates.clear()
    loc._xfeat_matchers[ext.height] = MapMatcher(SiftMap(desc, pids, pts))
    for s in sets:
        sel = SelectConfig(strategy=s, guided_features="xfeat")
        pnp = pnp_for(s, PnPConfig())
        t, res, nin = [], [], []
        for n in names:
            CUR["rgb"] = loc.ground_truth(n).rgb_HW3
            r = loc.localize(n, sel, pnp)
            t.append(r.t_err if r.ok else np.inf)
            if r.ok and r.inlier_mask_N.sum():
                uv, _ = project(scene.camera(n), loc.ground_truth(n).pose, r.xyz_N3[r.inlier_mask_N])
                res.append(np.median(np.linalg.norm(uv - r.uv_N2[r.inlier_mask_N], axis=1))); nin.append(r.n_inliers)
        print(f"{label:12s} {s:14s} median t {np.median(t)*100:.2f} cm  inliers {np.median(nin):.0f}  "
              f"inlier reproj under GT {np.median(res):.2f} px", flush=True)
