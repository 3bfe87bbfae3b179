"""Test-time augmentation probe (docs/mapping.md, A9): pixselect's pose on shifted and rescaled copies of each test
image. `.venv/bin/python tta.py SCENE CKPT [EVERY]`. Sets: base; the union of each copy's pixselect cells (in
original pixels); the mean of the copies' coordinates read (bilinearly) at the base cells."""
import sys, numpy as np, torch
from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.inference import predict
from pixviz.core.pnp import PnPConfig, solve
from pixviz.core.selection import SelectConfig, select
from pixviz.core.strategies import pnp_for
from pixviz.data.geometry import pose_error
from pixviz.data.scene import load_scene
import dataclasses

scene = load_scene(sys.argv[1]); model = load_checkpoint(sys.argv[2])[0]
every = int(sys.argv[3]) if len(sys.argv) > 3 else 2
torch.set_num_threads(2)
sel = SelectConfig(); pnp = pnp_for(sel.strategy, PnPConfig())
names = scene.test_names[::every]
SH = [(0, 0), (4, 0), (0, 4), (4, 4)]
H0 = model.conf.input_height
SC = [H0, int(H0 * 0.9) // 8 * 8, int(H0 * 1.1) // 8 * 8]

def shifted(rgb, dx, dy):
    pad = np.pad(rgb, ((dy, 0), (dx, 0), (0, 0)), mode="reflect")
    return pad[:rgb.shape[0], :rgb.shape[1]]

def pose(uv, xyz, cam, gt):
    r = solve(uv.astype(np.float64), xyz.astype(np.float64), cam, pnp)
    return pose_error(r.pose, gt)[0] if r.pose is not None else np.inf

res = {k: [] for k in ["base", "union_shift", "mean_shift", "union_scale", "mean_scale", "union_all"]}
for n, name in enumerate(names):
    rgb = scene.load_rgb(name); cam = scene.camera(name); gt = scene.pose(name)
    preds = []
    for dx, dy in SH:
        p = predict(model, shifted(rgb, dx, dy))
        uv = p.uv_hw2.reshape(-1, 2) - np.array([dx, dy])
        preds.append((p, uv))
    spreds = []
    for h in SC[1:]:
        model.conf = dataclasses.replace(model.conf, input_height=h)
        p = predict(model, rgb); spreds.append((p, p.uv_hw2.reshape(-1, 2)))
    model.conf = dataclasses.replace(model.conf, input_height=H0)
    p0, uv0 = preds[0]
    cells0 = select(p0.heatmap_hw, sel)
    xyz0 = p0.coords_at(cells0)
    res["base"].append(pose(uv0[cells0], xyz0, cam, gt))
    def union(ps):
        U, X = [], []
        for p, uv in ps:
            c = select(p.heatmap_hw, sel); U.append(uv[c]); X.append(p.coords_at(c))
        return np.concatenate(U), np.concatenate(X)
    res["union_shift"].append(pose(*union(preds), cam, gt))
    res["union_scale"].append(pose(*union([preds[0]] + spreds), cam, gt))
    res["union_all"].append(pose(*union(preds + spreds), cam, gt))
    # mean: each other prediction's dense coords, bilinearly read at the base cells' pixels
    def mean_at(ps):
        acc = [xyz0]
        for p, uv in ps:
            h, w = p.heatmap_hw.shape
            C = p.coords_hw3  # dense
            g = uv.reshape(h, w, 2)
            u0, v0 = g[0, 0]; du = g[0, 1, 0] - g[0, 0, 0]; dv = g[1, 0, 1] - g[0, 0, 1]
            q = uv0[cells0]
            fx = np.clip((q[:, 0] - u0) / du, 0, w - 1.001); fy = np.clip((q[:, 1] - v0) / dv, 0, h - 1.001)
            x0 = fx.astype(int); y0 = fy.astype(int); ax = (fx - x0)[:, None]; ay = (fy - y0)[:, None]
            v = (C[y0, x0] * (1 - ax) * (1 - ay) + C[y0, x0 + 1] * ax * (1 - ay) + C[y0 + 1, x0] * (1 - ax) * ay
                 + C[y0 + 1, x0 + 1] * ax * ay)
            acc.append(v)
        return np.mean(acc, 0)
    res["mean_shift"].append(pose(uv0[cells0], mean_at(preds[1:]), cam, gt))
    res["mean_scale"].append(pose(uv0[cells0], mean_at(spreds), cam, gt))
    if n % 10 == 0:
        print(n, {k: round(float(np.median(v)), 3) for k, v in res.items()}, flush=True)
print("FINAL", len(names), {k: round(float(np.median(v)), 3) for k, v in res.items()})
