"""Where a checkpoint's pose error comes from: the selected cells' classes, oracle selections, the error's shape.

    .venv/bin/python examples/error_anatomy.py SCENE CKPT [--every 1]

On every N-th test image of a scene with GT depth, at the default selection and PnP (docs/mapping.md, A2-A4):

- per class, the share of pixselect's cells and their median 3D error (the ``sky`` share: cells without depth);
- the median translation error of pixselect, of the same number of cells with the least GT coordinate error
  (``oracle``), and of the best as many among the heatmap's top 1000 (``oracle in top 1000``): what a selection that
  knew the error would give;
- the shape of pixselect's errors on its cells that reproject within the RANSAC threshold under the GT pose (what
  the pose rests on): the median component along the viewing ray and across it, and how far the predicted points
  reproject from their cells (pixels, median and mean offset).
"""

from __future__ import annotations

import argparse

import numpy as np

from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig, solve
from pixviz.core.selection import SelectConfig, select
from pixviz.core.strategies import pnp_for
from pixviz.data.geometry import pose_error
from pixviz.data.scene import Scene, load_scene
from pixviz.train.coord_eval import cell_ground_truth

TOP = 1000
SETS = ("pixselect", "oracle", f"oracle in top {TOP}")


def error_anatomy(scene: Scene, loc: Localizer, names: list[str]) -> dict:
    """The figures :func:`main` prints, for the test images ``names`` through ``loc`` (a trained network's
    localizer, or an oracle's).

    Returns:
        ``t_err``: per set of :data:`SETS`, the translation error per image (inf: no pose); ``classes``: per class,
        ``(share of pixselect's cells, median 3D error of those with depth)``; over pixselect's cells with depth that
        reproject within the RANSAC threshold under the GT pose: ``along``, ``across``, the medians of the error's
        components along and across the viewing ray; ``offset_px``, the median distance of the reprojections from
        the cells; ``mean_offset_px``, their mean ``(du, dv)``.
    """
    sel = SelectConfig()
    pnp = pnp_for(sel.strategy, PnPConfig())
    t_err: dict[str, list[float]] = {k: [] for k in SETS}
    labels, errs, along, across, offsets = [], [], [], [], []
    for name in names:
        pred, gt, cam = loc.prediction(name), loc.ground_truth(name), scene.camera(name)
        uv = pred.uv_hw2.reshape(-1, 2).astype(np.float64)
        xyz = pred.coords_hw3.reshape(-1, 3).astype(np.float64)
        gt_xyz = cell_ground_truth(scene, name, uv, gt.depth_HW)
        err = np.linalg.norm(xyz - gt_xyz, axis=1)
        err[~np.isfinite(err)] = np.inf  # no depth (sky): never among the least-error cells
        cells = select(pred.heatmap_hw, sel)
        top = np.argsort(-pred.heatmap_hw.ravel(), kind="stable")[:TOP]
        picks = (cells, np.argsort(err, kind="stable")[:len(cells)], top[np.argsort(err[top], kind="stable")][:len(cells)])
        for key, cs in zip(SETS, picks):
            r = solve(uv[cs], xyz[cs], cam, pnp)
            t_err[key].append(pose_error(r.pose, gt.pose)[0] if r.pose is not None else np.inf)
        if gt.semantics_HW is not None:
            h, w = gt.semantics_HW.shape
            labels.append(gt.semantics_HW[np.clip(uv[cells, 1].astype(int), 0, h - 1),
                                          np.clip(uv[cells, 0].astype(int), 0, w - 1)])
            errs.append(err[cells])
        ok = cells[np.isfinite(err[cells])]
        cam_N3 = xyz[ok] @ gt.pose.R.T + gt.pose.t
        front = cam_N3[:, 2] > 0
        ok, cam_N3 = ok[front], cam_N3[front]
        off = np.asarray(cam.img_from_cam(np.ascontiguousarray(cam_N3))) - uv[ok]
        near = np.linalg.norm(off, axis=1) <= pnp.reproj_threshold  # the cells RANSAC could keep at the GT pose
        ok, off = ok[near], off[near]
        e = xyz[ok] - gt_xyz[ok]
        ray = gt_xyz[ok] - gt.pose.center
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        a = (e * ray).sum(1)
        along.append(np.abs(a))
        across.append(np.linalg.norm(e - a[:, None] * ray, axis=1))
        offsets.append(off)
    classes = {}
    if labels:
        lab, er = np.concatenate(labels), np.concatenate(errs)
        for cid, cls in scene.semantic_classes.items():
            m = lab == cid
            finite = er[m][np.isfinite(er[m])]
            classes[cls["name"]] = (float(m.mean()), float(np.median(finite)) if len(finite) else np.nan)
    off = np.concatenate(offsets)
    return {"t_err": t_err, "classes": classes, "along": float(np.median(np.concatenate(along))),
            "across": float(np.median(np.concatenate(across))),
            "offset_px": float(np.median(np.linalg.norm(off, axis=1))), "mean_offset_px": off.mean(0).tolist()}


def report(stats: dict) -> str:
    """The printed form of :func:`error_anatomy`'s figures."""
    lines = [f"{key:20s}: median t {np.median(t):.3g} ({len(t)} images)" for key, t in stats["t_err"].items()]
    lines += [f"class {name:18s}: {share:6.1%} of pixselect's cells, median 3D error {e:.3g}"
              for name, (share, e) in stats["classes"].items()]
    du, dv = stats["mean_offset_px"]
    lines.append(f"cells within the RANSAC threshold at the GT pose: error along the ray {stats['along']:.3g}, across "
                 f"it {stats['across']:.3g}; reprojected {stats['offset_px']:.3g} px from the cells (mean offset "
                 f"{du:.2f}, {dv:.2f} px)")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("ckpt")
    ap.add_argument("--every", type=int, default=1, help="use every N-th test image")
    args = ap.parse_args()
    scene = load_scene(args.scene)
    model, _ = load_checkpoint(args.ckpt, scene=scene)
    print(report(error_anatomy(scene, Localizer(scene, model), scene.test_names[::args.every])))


if __name__ == "__main__":
    main()
