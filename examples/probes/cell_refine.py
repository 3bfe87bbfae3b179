"""Probe (not the package): pixselect's cells refined against the train views by warped-patch correlation.

    .venv/bin/python examples/probes/cell_refine.py SCENE CKPT [EVERY] [SEARCH] [VIEWS]

The head's coordinates scatter laterally by ~6 px, coherently over 3-6 cells (docs/mapping.md, A4/A6). Here each
selected cell's query patch (15 x 15 px around the cell centre) is warped by the first pose into a train view near
that pose (through the plane through the predicted point facing the query camera), searched for +-SEARCH px around
where the predicted point projects, and the point moved onto the train ray through the correlation's peak at its
predicted depth in that view; PnP again. VIEWS > 1: the point triangulated from its peaks in that many views instead.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.patch_align import FLAT_STD, AlignConfig, TrainImages, ncc_peaks, refine, to_gray, warp_patches
from pixviz.core.pnp import PnPConfig, solve
from pixviz.core.selection import SelectConfig
from pixviz.core.strategies import pnp_for
from pixviz.data.geometry import pose_error, project, unproject
from pixviz.data.scene import load_scene


class _Query:
    def __init__(self, gray, camera, pose):
        self._g, self._c, self.poses = gray, camera, {-1: pose}

    def camera(self, i):
        return self._c

    def gray(self, i):
        return self._g


def nearest_views(train: TrainImages, pose, k: int) -> list[int]:
    ids = np.array(list(train.poses))
    c = np.array([train.poses[i].center for i in ids])
    fwd = np.array([train.poses[i].R[2] for i in ids])
    ang = np.degrees(np.arccos(np.clip(fwd @ pose.R[2], -1, 1)))
    d = np.linalg.norm(c - pose.center, axis=1) + 0.1 * ang  # metres + a tenth of a metre per degree
    return [int(i) for i in ids[np.argsort(d)[:k]]]


def refine_points(train, qgray, qcam, pose, uv, xyz, search, n_views, cand=6, min_ncc=0.8):
    """New 3D for each cell (NaN where no view aligned it)."""
    half = AlignConfig().half
    src = _Query(qgray, qcam, pose)
    views = nearest_views(train, pose, cand)
    hits = [[] for _ in range(len(uv))]  # per cell: (view, peak uv, ncc)
    for v in views:
        cam, vp = train.camera(v), train.poses[v]
        patches, centre, valid = warp_patches(src, np.full(len(uv), -1), uv, xyz, cam, vp, half)
        inside = valid & (centre[:, 0] > half + search) & (centre[:, 1] > half + search) \
            & (centre[:, 0] < cam.width - half - search) & (centre[:, 1] < cam.height - half - search) \
            & (patches.std((1, 2)) >= FLAT_STD)
        k = np.flatnonzero(inside)
        if not len(k):
            continue
        gray = train.gray(v).astype(np.float32)
        off, peak = ncc_peaks(gray, centre[k], patches[k], search)
        ok = peak >= min_ncc
        k, pos = k[ok], centre[k[ok]] + off[ok]
        pos = refine(gray, pos, patches[k])
        for j, p, s in zip(k, pos, peak[ok]):
            hits[j].append((v, p, s))
    out = np.full_like(xyz, np.nan)
    for j, h in enumerate(hits):
        if not h:
            continue
        if n_views <= 1 or len(h) < 2:
            if n_views > 1:
                continue
            v, p, _ = max(h, key=lambda e: e[2])
            vp = train.poses[v]
            z = vp.transform(xyz[j:j + 1])[0, 2]
            out[j] = unproject(train.camera(v), vp, p[None], np.array([z]))[0]
        else:
            h = sorted(h, key=lambda e: -e[2])[:n_views]
            A = []
            for v, p, _ in h:
                P = np.hstack([train.poses[v].R, train.poses[v].t[:, None]])
                x = train.camera(v).cam_from_img(p[None])[0]
                A += [x[0] * P[2] - P[0], x[1] * P[2] - P[1]]
            X = np.linalg.svd(np.array(A))[2][-1]
            out[j] = X[:3] / X[3]
    return out


def main() -> None:
    scene_dir, ckpt = sys.argv[1], sys.argv[2]
    every = int(sys.argv[3]) if len(sys.argv) > 3 else 2
    search = int(sys.argv[4]) if len(sys.argv) > 4 else 8
    n_views = int(sys.argv[5]) if len(sys.argv) > 5 else 1
    scene = load_scene(scene_dir)
    model, _ = load_checkpoint(ckpt)
    loc = Localizer(scene, model)
    train = TrainImages(scene)
    sel = SelectConfig()
    pnp = pnp_for(sel.strategy, PnPConfig())
    tight = pnp_for("guided", PnPConfig())  # matched keypoints' threshold: the refined points are sub-pixel
    rows = {k: [] for k in ("pixselect", "refined+rest", "refined only", "refined x2")}
    lat = {"before": [], "after": []}
    ms = []
    names = scene.test_names[::every]
    for n, name in enumerate(names):
        r = loc.localize(name, sel, pnp)
        gt = scene.pose(name)
        rows["pixselect"].append(r.t_err if r.pose is not None else np.inf)
        if r.pose is None:
            for k in list(rows)[1:]:
                rows[k].append(np.inf)
            continue
        cam = scene.camera(name)
        qgray = to_gray(scene.load_rgb(name))
        pose = r.pose
        for it, key in enumerate(("refined+rest", "refined x2")):
            t0 = time.perf_counter()
            new = refine_points(train, qgray, cam, pose, r.uv_N2, r.xyz_N3, search, n_views)
            ms.append((time.perf_counter() - t0) * 1e3)
            ok = np.isfinite(new).all(1)
            mixed = np.where(ok[:, None], new, r.xyz_N3)
            res = solve(r.uv_N2, mixed, cam, tight)
            rows[key].append(pose_error(res.pose, gt)[0] if res.pose is not None else np.inf)
            if it == 0:
                only = solve(r.uv_N2[ok], new[ok], cam, tight) if ok.sum() >= 6 else None
                rows["refined only"].append(pose_error(only.pose, gt)[0] if only and only.pose is not None else np.inf)
                # lateral error under the GT pose: reprojection distance from the cell, before and after
                for tag, X in (("before", r.xyz_N3[ok]), ("after", new[ok])):
                    p, _ = project(cam, gt, X)
                    lat[tag].extend(np.linalg.norm(p - r.uv_N2[ok], axis=1).tolist())
                frac = ok.mean()
            if res.pose is not None:
                pose = res.pose
        print(f"{n + 1}/{len(names)} {name}: pixselect {rows['pixselect'][-1]:.2f} refined "
              f"{rows['refined+rest'][-1]:.2f} only {rows['refined only'][-1]:.2f} x2 {rows['refined x2'][-1]:.2f} "
              f"aligned {frac:.2f}", flush=True)
    for k, v in rows.items():
        print(f"{k:14s} median t {np.median(v):.3f} m")
    print(f"refine ms per pass: median {np.median(ms):.1f}")
    for k, v in lat.items():
        print(f"reprojection under GT {k}: median {np.nanmedian(v):.2f} px, p75 {np.nanpercentile(v, 75):.2f}")


if __name__ == "__main__":
    main()
