"""Probe (WARP=1: each template warped by the homography of a plane through the point, facing the template's camera):
the XFeat map's observations aligned by patch correlation, re-triangulated, and query matches aligned the
same way (no oracle in the pipeline; GT depth only to measure); default scene.

Usage: python examples/probes/xfeat_ncc_map.py SCENE CKPT OBS.npz [EVERY] [HALF] [SEARCH] [MIN_NCC] [REF]
OBS.npz: written by xfeat_ncc.py (the XFeat map with every observation's image and uv). Per point, the master
observation is the one whose camera is nearest the mean of its observers'; every other observation is moved to
where its patch correlates best with the master's (+-SEARCH px, parabola), dropped below MIN_NCC, and the point is
triangulated again (DLT on the kept ones, >= 2, then checked at 1.5 px). A query's match is aligned to the master's
patch (REF=master) or to the aligned observation nearest its first pose (REF=nearest), then PnP again.
"""
import sys, time
import cv2
import numpy as np
from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig, solve
from pixviz.core.selection import SelectConfig
from pixviz.core.sift import MapMatcher, SiftMap
from pixviz.core.strategies import pnp_for
from pixviz.data.geometry import pose_error, project, unproject
from pixviz.data.scene import load_scene

scene = load_scene(sys.argv[1]); model = load_checkpoint(sys.argv[2])[0]
from pathlib import Path
from pixviz.core import feature_map
if not Path(sys.argv[3]).is_file():  # as xfeat_ncc.py writes it
    _l = Localizer(scene, model, feature_maps=None)
    fmap, tri = feature_map.build(scene, _l.xfeat_extractor(_l.xfeat_height(SelectConfig(strategy="xfeat"))))
    _tr = list(scene.train_names); oi, ou = [], []
    for img in tri.images.values():
        for p2 in img.points2D:
            if p2.has_point3D():
                oi.append(_tr.index(img.name)); ou.append(np.asarray(p2.xy))
    np.savez(sys.argv[3], desc=fmap.descriptors_MD.astype(np.float16).astype(np.float32), pids=fmap.point_ids_M,
             xyz=fmap.xyz_M3, obs_img=np.array(oi), obs_uv=np.array(ou))
z = np.load(sys.argv[3]); desc, pids, xyz, obs_img, obs_uv = z["desc"], z["pids"], z["xyz"], z["obs_img"], z["obs_uv"]
every = int(sys.argv[4]) if len(sys.argv) > 4 else 2
H = int(sys.argv[5]) if len(sys.argv) > 5 else 7
S = int(sys.argv[6]) if len(sys.argv) > 6 else 3
MIN_NCC = float(sys.argv[7]) if len(sys.argv) > 7 else 0.7
REF = sys.argv[8] if len(sys.argv) > 8 else "nearest"
WARP = int(sys.argv[9]) if len(sys.argv) > 9 else 0
train = list(scene.train_names)
loc = Localizer(scene, model, feature_maps=None)
ext = loc.xfeat_extractor(loc.xfeat_height(SelectConfig(strategy="xfeat")))
gray = [cv2.cvtColor(scene.load_rgb(n), cv2.COLOR_RGB2GRAY).astype(np.float32) for n in train]
poses = [scene.pose(n) for n in train]; cams = [scene.camera(n) for n in train]
centres = np.array([p.center for p in poses])
P = [np.hstack([p.R, p.t[:, None]]) for p in poses]

def par(l, m, r):
    d = l - 2 * m + r
    return 0.5 * (l - r) / d if d < 0 else 0.0

def align(img, uv, tpl):
    """uv moved to where tpl correlates best in img around it, or None."""
    win = cv2.getRectSubPix(img, (2 * (H + S) + 1, 2 * (H + S) + 1), (float(uv[0] - 0.5), float(uv[1] - 0.5)))
    c = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)
    y, x = np.unravel_index(np.argmax(c), c.shape)
    if c[y, x] < MIN_NCC or not (0 < x < 2 * S and 0 < y < 2 * S):
        return None
    return uv + np.array([x - S + par(c[y, x - 1], c[y, x], c[y, x + 1]), y - S + par(c[y - 1, x], c[y, x], c[y + 1, x])])

def patch(i, uv):
    return cv2.getRectSubPix(gray[i], (2 * H + 1, 2 * H + 1), (float(uv[0] - 0.5), float(uv[1] - 0.5)))

GRID = np.stack(np.meshgrid(np.arange(-H, H + 1), np.arange(-H, H + 1)), -1).reshape(-1, 2).astype(np.float64)

def warped(src_img, src_cam, src_pose, src_uv, X, dst_cam, dst_pose):
    """The source patch at src_uv as the destination camera sees it (the plane through X facing the source camera),
    centred where src_uv maps; or None."""
    xm = src_pose.R @ X + src_pose.t; d = np.linalg.norm(xm); n = xm / d
    R = dst_pose.R @ src_pose.R.T; t = dst_pose.t - R @ src_pose.t
    Hn = R + np.outer(t, n) / d
    um = np.append(src_cam.cam_from_img(src_uv[None])[0], 1.0)
    xo = Hn @ um
    if xo[2] <= 0:
        return None
    c = dst_cam.img_from_cam(xo[None])[0]
    ro = np.hstack([dst_cam.cam_from_img(c + GRID), np.ones((len(GRID), 1))])
    xs = np.linalg.solve(Hn, ro.T).T
    xs *= np.sign(xs[:, 2:3])
    if (xs[:, 2] <= 1e-9).any():
        return None
    src = src_cam.img_from_cam(xs) - 0.5
    mx = src[:, 0].reshape(2 * H + 1, 2 * H + 1).astype(np.float32); my = src[:, 1].reshape(2 * H + 1, 2 * H + 1).astype(np.float32)
    return cv2.remap(src_img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

def template(src_i, src_uv, X, dst_cam, dst_pose):
    if not WARP:
        return patch(src_i, src_uv)
    return warped(gray[src_i], cams[src_i], poses[src_i], src_uv, X, dst_cam, dst_pose)

def triangulate(ims, uvs):
    A = []
    for i, uv in zip(ims, uvs):
        x = cams[i].cam_from_img(uv[None])[0]
        A += [x[0] * P[i][2] - P[i][0], x[1] * P[i][2] - P[i][1]]
    X = np.linalg.svd(np.array(A))[2][-1]
    return X[:3] / X[3]

t0 = time.time()
rows_of = {}
for r, p in enumerate(pids):
    rows_of.setdefault(int(p), []).append(r)
new_uv = obs_uv.copy(); keep = np.zeros(len(pids), bool); master_of = {}; new_xyz = {}
for p, rows in rows_of.items():
    rows = np.array(rows); ims = obs_img[rows]
    m = rows[int(np.argmin(np.linalg.norm(centres[ims] - centres[ims].mean(0), axis=1)))]
    master_of[p] = m
    tpl = patch(int(obs_img[m]), obs_uv[m]); keep[m] = True
    if tpl.std() < 2:
        keep[rows] = True; new_xyz[p] = xyz[rows[0]]; continue
    for r in rows:
        if r != m:
            i = int(obs_img[r]); tw = template(int(obs_img[m]), obs_uv[m], xyz[rows[0]], cams[i], poses[i])
            a = None if tw is None or tw.std() < 2 else align(gray[i], obs_uv[r], tw)
            if a is not None:
                new_uv[r] = a; keep[r] = True
    k = rows[keep[rows]]
    X = triangulate(obs_img[k], new_uv[k]) if len(k) >= 2 else xyz[rows[0]]
    errs = [np.linalg.norm(project(cams[int(obs_img[r])], poses[int(obs_img[r])], X[None])[0][0] - new_uv[r]) for r in k]
    new_xyz[p] = X if len(k) >= 2 and np.median(errs) < 1.5 else xyz[rows[0]]
print(f"map aligned in {time.time() - t0:.0f} s: {keep.mean():.2f} of the observations kept", flush=True)
xyz2 = np.array([new_xyz[int(p)] for p in pids])
# measured: each point against its master observation back-projected with the GT depth
err0, err1 = [], []
for p, m in (list(master_of.items())[::10] if scene.has_depth else []):
    i = int(obs_img[m]); d = scene.depth(train[i])[int(obs_uv[m][1]), int(obs_uv[m][0])]
    if np.isfinite(d) and d > 0:
        g = unproject(cams[i], poses[i], obs_uv[m][None], np.array([d]))[0]
        err0.append(np.linalg.norm(xyz[rows_of[p][0]] - g)); err1.append(np.linalg.norm(new_xyz[p] - g))
if err0:
    print(f"points against the master's GT: triangulated {np.median(err0)*100:.1f} cm, aligned {np.median(err1)*100:.1f} cm", flush=True)

pid_of_xyz = {tuple(np.round(x, 9)): int(p) for x, p in zip(xyz, pids)}
loc._xfeat_matchers[ext.height] = MapMatcher(SiftMap(desc, pids, xyz))
for s in ["xfeat", "guided_noheat", "guided"]:
    sel = SelectConfig(strategy=s, guided_features="xfeat"); pnp = pnp_for(s, PnPConfig())
    acc = {k: [] for k in ("as is", "aligned map", "aligned map + query")}; res = {k: [] for k in acc}; ms = []
    for n in scene.test_names[::every]:
        r = loc.localize(n, sel, pnp); cam = scene.camera(n); gt = loc.ground_truth(n).pose
        if not r.ok:
            for k in acc: acc[k].append(np.inf)
            continue
        t1 = time.perf_counter()
        gq = cv2.cvtColor(loc.ground_truth(n).rgb_HW3, cv2.COLOR_RGB2GRAY).astype(np.float32)
        c0 = r.pose.center; uv_r, x2 = [], []
        for uv, x in zip(r.uv_N2, r.xyz_N3):
            p = pid_of_xyz[tuple(np.round(x, 9))]; rows = np.array(rows_of[p])
            if REF == "master":
                ref = master_of[p]
            else:
                rows = rows[keep[rows]]
                ref = rows[int(np.argmin(np.linalg.norm(centres[obs_img[rows]] - c0, axis=1)))]
            tq = template(int(obs_img[ref]), new_uv[ref], new_xyz[p], cam, r.pose)
            a = None if tq is None or tq.std() < 2 else align(gq, uv, tq)
            uv_r.append(uv if a is None else a); x2.append(new_xyz[p])
        uv_r, x2 = np.array(uv_r), np.array(x2); ms.append((time.perf_counter() - t1) * 1e3)
        for k, (u, x) in {"as is": (r.uv_N2, r.xyz_N3), "aligned map": (r.uv_N2, x2), "aligned map + query": (uv_r, x2)}.items():
            q = solve(u, x, cam, pnp)
            if q.pose is None:
                acc[k].append(np.inf); continue
            acc[k].append(pose_error(q.pose, gt)[0]); mk = q.inlier_mask
            if mk.sum():
                res[k].append(np.median(np.linalg.norm(project(cam, gt, x[mk])[0] - u[mk], axis=1)))
    if s == "xfeat":
        loc._xfeat_matchers.clear()  # (nothing: the same map serves all)
        loc._xfeat_matchers[ext.height] = MapMatcher(SiftMap(desc, pids, xyz))
    print(s, f"(query alignment {np.median(ms):.0f} ms, python)", flush=True)
    for k in acc:
        print(f"  {k:22s} median t {np.median(acc[k]) * 100:.2f} cm  residual under GT {np.median(res[k]):.2f} px", flush=True)
