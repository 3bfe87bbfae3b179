import os, time, pickle, numpy as np
from pathlib import Path
import pixviz.core.patch_align as pa
from pixviz.core.patch_align import _grid, _sample
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
from pixviz.core.selection import SelectConfig

def warp2(views, src_ids_N, src_uv_N2, X_N3, dst_cam, dst_pose, half):
    n, side = len(src_uv_N2), 2 * half + 1
    if not n:
        return np.zeros((0, side, side), np.float32), np.zeros((0, 2)), np.zeros(0, bool)
    ids, inv = np.unique(np.asarray(src_ids_N), return_inverse=True)
    inv = inv.reshape(-1)
    poses = [views.poses[int(i)] for i in ids]
    R_s = np.stack([p.R for p in poses])[inv]
    t_s = np.stack([p.t for p in poses])[inv]
    cams = [views.camera(i) for i in ids]
    key = np.array([getattr(c, "camera_id", -1) for c in cams])
    if (key < 0).any():
        key = np.arange(len(ids))
    cam_of_row = key[inv]
    groups = [(np.flatnonzero(cam_of_row == c), cams[int(np.flatnonzero(key == c)[0])]) for c in np.unique(key)]
    uv = np.asarray(src_uv_N2, np.float64)
    ray = np.ones((n, 3))
    for k, cam in groups:
        ray[k, :2] = cam.cam_from_img(uv[k])
    x_src = np.einsum("nij,nj->ni", R_s, X_N3) + t_s
    d = np.maximum(np.linalg.norm(x_src, axis=1), 1e-12)[:, None, None]
    R = np.einsum("ij,nkj->nik", dst_pose.R, R_s)
    t = dst_pose.t[None] - np.einsum("nij,nj->ni", R, t_s)
    H_N33 = R + t[:, :, None] * x_src[:, None, :] / d ** 2
    x_dst = np.einsum("nij,nj->ni", H_N33, ray)
    valid = (x_dst[:, 2] > 1e-9) & (np.abs(np.linalg.det(H_N33)) > 1e-12)
    x_dst[~valid] = (0.0, 0.0, 1.0)
    H_N33[~valid] = np.eye(3)
    centre = dst_cam.img_from_cam(x_dst)
    valid &= np.isfinite(centre).all(1)
    centre[~valid] = 0.0
    pts = (centre[:, None, :] + _grid(half)[None]).reshape(-1, 2)
    ray_dst = np.hstack([dst_cam.cam_from_img(pts), np.ones((len(pts), 1))]).reshape(n, -1, 3)
    back = ray_dst @ np.linalg.inv(H_N33).transpose(0, 2, 1)
    back *= np.sign(back[..., 2:3])
    valid &= (back[..., 2] > 1e-9).all(1)
    back[~valid] = (0.0, 0.0, 1.0)
    src_px = np.empty((n, side * side, 2))
    for k, cam in groups:
        src_px[k] = cam.img_from_cam(back[k].reshape(-1, 3)).reshape(len(k), -1, 2)
    ok = np.isfinite(src_px).all((1, 2))
    valid &= ok
    src_px[~ok] = 0.0
    patches = np.zeros((n, side, side), np.float32)
    order = np.argsort(inv, kind="stable")
    bounds = np.searchsorted(inv[order], np.arange(len(ids) + 1))
    for j, i in enumerate(ids):
        k = order[bounds[j]:bounds[j + 1]]
        patches[k] = _sample(views.gray(i), src_px[k], side)
    return patches, centre, valid

if __name__ == "__main__":
    scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
    caps = pickle.load(open("/tmp/pv/s25/caps_align.pkl", "rb"))
    loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
    obs = loc._observations(loc.xfeat_height(SelectConfig(strategy="guided", guided_features="xfeat")))
    for i in obs.train.names: obs.train.gray(i)
    def t(f, k=7):
        f(); ts = []
        for _ in range(k):
            t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
        return float(np.median(ts))
    a = b = 0; same = 0
    for gray, cam, pose, uv, xyz, pids in caps:
        ref = obs.nearest(np.asarray(pids), pose.center); k = np.flatnonzero(ref >= 0)
        args = (obs.train, obs.image_ids_M[ref[k]], obs.uv_M2[ref[k]], xyz[k], cam, pose, obs.conf.half)
        a += t(lambda: pa.warp_patches(*args)); b += t(lambda: warp2(*args))
        x, y = pa.warp_patches(*args), warp2(*args)
        same += all(np.array_equal(u, v) for u, v in zip(x, y))
    print("old", a / len(caps), "new", b / len(caps), "identical", same, "of", len(caps))
