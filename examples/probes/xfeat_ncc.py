"""Probe: XFeat matches refined by patch alignment (NCC) against a reference observation; default scene.

Usage: python examples/probes/xfeat_ncc.py SCENE CKPT OUT.npz [EVERY] [HALF] [SEARCH] [MIN_NCC]
The XFeat map is built as pixviz.core.feature_map.build (cached in OUT.npz with every observation's image and uv).
Per query: the strategy's matches and pose (as `pixviz compare`); then each match's point gets a reference
observation (the train view whose camera is nearest the first pose's), the query keypoint is moved to where that
observation's patch correlates best (+-SEARCH px, sub-pixel by a parabola), and PnP runs again. The 3D of a match is
the map's triangulated point, or (an oracle bound) the reference observation back-projected with the GT depth.
"""
import sys, time
from pathlib import Path
import cv2
import numpy as np
from pixviz.core import feature_map
from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig, solve
from pixviz.core.selection import SelectConfig
from pixviz.core.sift import MapMatcher, SiftMap
from pixviz.core.strategies import pnp_for
from pixviz.data.geometry import pose_error, project, unproject
from pixviz.data.scene import load_scene

scene = load_scene(sys.argv[1]); model = load_checkpoint(sys.argv[2])[0]; out = Path(sys.argv[3])
every = int(sys.argv[4]) if len(sys.argv) > 4 else 2
H = int(sys.argv[5]) if len(sys.argv) > 5 else 7
S = int(sys.argv[6]) if len(sys.argv) > 6 else 3
MIN_NCC = float(sys.argv[7]) if len(sys.argv) > 7 else 0.7
loc = Localizer(scene, model, feature_maps=None)
ext = loc.xfeat_extractor(loc.xfeat_height(SelectConfig(strategy="xfeat")))
train = list(scene.train_names)
if not out.is_file():
    t0 = time.time(); fmap, tri = feature_map.build(scene, ext); print("build", round(time.time() - t0), flush=True)
    obs_img, obs_uv = [], []
    for img in tri.images.values():  # the map's rows: each image's observations in order (feature_map.build)
        for p in img.points2D:
            if p.has_point3D():
                obs_img.append(train.index(img.name)); obs_uv.append(np.asarray(p.xy))
    np.savez(out, desc=fmap.descriptors_MD.astype(np.float16).astype(np.float32), pids=fmap.point_ids_M,
             xyz=fmap.xyz_M3, obs_img=np.array(obs_img), obs_uv=np.array(obs_uv))
z = np.load(out); desc, pids, xyz, obs_img, obs_uv = z["desc"], z["pids"], z["xyz"], z["obs_img"], z["obs_uv"]
assert len(obs_img) == len(pids)
rows_of = {}
for r, p in enumerate(pids):
    rows_of.setdefault(int(p), []).append(r)
pid_of_xyz = {tuple(np.round(x, 9)): int(p) for x, p in zip(xyz, pids)}
centres = np.array([scene.pose(n).center for n in train])
gray = {}
def g(i):
    if i not in gray:
        gray[i] = cv2.cvtColor(scene.load_rgb(train[i]), cv2.COLOR_RGB2GRAY).astype(np.float32)
    return gray[i]
depth = {}
def oracle(row):
    i = int(obs_img[row]); n = train[i]
    if i not in depth:
        depth[i] = scene.depth(n)
    uv = obs_uv[row]; d = depth[i][int(uv[1]), int(uv[0])]
    return unproject(scene.camera(n), scene.pose(n), uv[None], np.array([d]))[0] if np.isfinite(d) and d > 0 else None

def align(gq, uv, row):
    tpl = cv2.getRectSubPix(g(int(obs_img[row])), (2 * H + 1, 2 * H + 1), tuple(map(float, obs_uv[row] - 0.5)))
    win = cv2.getRectSubPix(gq, (2 * (H + S) + 1, 2 * (H + S) + 1), tuple(map(float, uv - 0.5)))
    if tpl.std() < 2:
        return None
    c = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)
    y, x = np.unravel_index(np.argmax(c), c.shape)
    if c[y, x] < MIN_NCC or not (0 < x < 2 * S and 0 < y < 2 * S):
        return None
    def par(l, m, r):
        d = l - 2 * m + r
        return 0.5 * (l - r) / d if d < 0 else 0.0
    return uv + np.array([x - S + par(c[y, x - 1], c[y, x], c[y, x + 1]), y - S + par(c[y - 1, x], c[y, x], c[y + 1, x])])

loc._xfeat_matchers[ext.height] = MapMatcher(SiftMap(desc, pids, xyz))
names = scene.test_names[::every]
for s in ["xfeat", "guided_noheat"]:
    sel = SelectConfig(strategy=s, guided_features="xfeat"); pnp = pnp_for(s, PnPConfig())
    acc = {k: [] for k in ("as is", "oracle 3D", "refined", "refined + oracle 3D")}; res = {k: [] for k in acc}; moved = []
    for n in names:
        r = loc.localize(n, sel, pnp); cam = scene.camera(n); gt = loc.ground_truth(n).pose
        if not r.ok:
            for k in acc: acc[k].append(np.inf)
            continue
        gq = cv2.cvtColor(loc.ground_truth(n).rgb_HW3, cv2.COLOR_RGB2GRAY).astype(np.float32)
        c0 = r.pose.center
        uv_a, x_tri, x_or, uv_r, ok_r = [], [], [], [], []
        for uv, x in zip(r.uv_N2, r.xyz_N3):
            rows = rows_of[pid_of_xyz[tuple(np.round(x, 9))]]
            row = rows[int(np.argmin(np.linalg.norm(centres[obs_img[rows]] - c0, axis=1)))]
            xo = oracle(row); uvr = align(gq, uv, row)
            uv_a.append(uv); x_tri.append(x); x_or.append(x if xo is None else xo)
            uv_r.append(uv if uvr is None else uvr); ok_r.append(uvr is not None)
        uv_a, x_tri, x_or, uv_r = map(np.array, (uv_a, x_tri, x_or, uv_r)); moved.append(np.mean(ok_r))
        for k, (u, x) in {"as is": (uv_a, x_tri), "oracle 3D": (uv_a, x_or), "refined": (uv_r, x_tri),
                          "refined + oracle 3D": (uv_r, x_or)}.items():
            p = solve(u, x, cam, pnp)
            if p.pose is None:
                acc[k].append(np.inf); continue
            acc[k].append(pose_error(p.pose, gt)[0])
            m = p.inlier_mask
            if m.sum():
                res[k].append(np.median(np.linalg.norm(project(cam, gt, x[m])[0] - u[m], axis=1)))
    print(s, f"aligned {np.median(moved):.2f} of the matches", flush=True)
    for k in acc:
        print(f"  {k:22s} median t {np.median(acc[k]) * 100:.2f} cm  residual under GT {np.median(res[k]):.2f} px", flush=True)
