"""Probe: XFeat keypoints (map and query) detected by XFeat's keypoint head on the image upscaled FACTOR x, described
at 1x (the same descriptors as the map's and the query's usual ones); default scene.

Usage: python examples/probes/xfeat_subpix.py SCENE CKPT OUT.npz FACTOR NMS [EVERY] [SETS]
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
out = Path(sys.argv[3]); factor = float(sys.argv[4]); nms = int(sys.argv[5])
every = int(sys.argv[6]) if len(sys.argv) > 6 else 2
sets = sys.argv[7].split(",") if len(sys.argv) > 7 else ["xfeat", "guided_noheat", "guided"]
CUR = {"rgb": None}
orig_detect, orig_maps = xf.detect, xf.XFeatExtractor.maps

import torch
def detect(maps, **kw):
    rgb = CUR["rgb"]; W, H = maps.size_in
    W2, H2 = int(round(W * factor / 8)) * 8, int(round(H * factor / 8)) * 8
    img = cv2.resize(rgb, (W2, H2), interpolation=cv2.INTER_LINEAR)
    net = loc_model_net[0]
    with torch.inference_mode():
        x = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255.0
        g = net.norm(x.mean(1, keepdim=True))
        k = net.keypoint_head(net._unfold2d(g, ws=8))
    sx, sy = maps.scale_xy
    m2 = xf.XFeatMaps(maps.feats_1Dhw, k.half(), maps.reliability_11hw, (sx * W2 / W, sy * H2 / H), (W2, H2))
    xf.NMS_KERNEL = nms
    f = orig_detect(m2, **kw)
    return xf.Features(f.uv_F2, xf.descriptors_at(maps, f.uv_F2), f.score_F, f.ms)

def maps(self, rgb):
    CUR["rgb"] = rgb
    return orig_maps(self, rgb)

xf.detect = detect; feature_map.detect = detect; xf.XFeatExtractor.maps = maps
loc = Localizer(scene, model, feature_maps=None)
loc_model_net = [model.backbone.net]
ext = loc.xfeat_extractor(loc.xfeat_height(SelectConfig(strategy="xfeat")))
if out.is_file():
    z = np.load(out); desc, pids, xyz, oxyz = z["desc"], z["pids"], z["xyz"], z["oxyz"]
else:
    t0 = time.time(); fmap, tri = feature_map.build(scene, ext); print("build", round(time.time() - t0), flush=True)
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
