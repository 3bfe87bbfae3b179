"""Where a checkpoint's pose error comes from: the selected cells' classes, oracle selections, the error's shape.

    .venv/bin/python examples/error_anatomy.py SCENE CKPT [--every 1]

On every N-th test image of a scene with GT depth, at the default selection and PnP (docs/mapping.md, A2-A4):

- per class, the share of pixselect's cells and their median 3D error (the ``sky`` share: cells without depth);
- the median translation error of pixselect, of the same number of cells with the least GT coordinate error
  (``oracle``), and of the best as many among the heatmap's top 1000 (``oracle in top 1000``): what a selection that
  knew the error would give;
- the shape of pixselect's errors on its cells that reproject within the RANSAC threshold under the GT pose (what
  the pose rests on): the median component along the viewing ray and across it, and how far the predicted points
  reproject from their cells (pixels, median and mean offset);
- the structure of those offsets over all cells within the threshold (A6): their correlation between two cells by
  the cells' distance, and pixselect's pose from GT coordinates moved by them (``lateral``: each cell's own offset,
  depth exact, the other cells as predicted) and by the same offsets shuffled among the image's cells (``lateral
  shuffled``): what their spatial coherence costs beyond their size.
"""

from __future__ import annotations

import argparse

import numpy as np

from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig, solve
from pixviz.core.selection import SelectConfig, select
from pixviz.core.strategies import pnp_for
from pixviz.data.geometry import pose_error, project, unproject
from pixviz.data.scene import Scene, load_scene
from pixviz.train.coord_eval import cell_ground_truth

TOP = 1000
SETS = ("pixselect", "oracle", f"oracle in top {TOP}")
LATERAL = ("lateral", "lateral shuffled")
DIST_CELLS = (0, 1.5, 3, 6, 12, 24)  # bins of the distance between two cells (cells), the last open
PAIRS = 20_000  # random cell pairs per image for the correlation


def error_anatomy(scene: Scene, loc: Localizer, names: list[str]) -> dict:
    """The figures :func:`main` prints, for the test images ``names`` through ``loc`` (a trained network's
    localizer, or an oracle's).

    Returns:
        ``t_err``: per set of :data:`SETS` and :data:`LATERAL`, the translation error per image (inf: no pose);
        ``corr``: per lower edge of :data:`DIST_CELLS`, the correlation of two cells' offsets; ``classes``: per class,
        ``(share of pixselect's cells, median 3D error of those with depth)``; over pixselect's cells with depth that
        reproject within the RANSAC threshold under the GT pose: ``along``, ``across``, the medians of the error's
        components along and across the viewing ray; ``offset_px``, the median distance of the reprojections from
        the cells; ``mean_offset_px``, their mean ``(du, dv)``.
    """
    sel = SelectConfig()
    pnp = pnp_for(sel.strategy, PnPConfig())
    t_err: dict[str, list[float]] = {k: [] for k in SETS + LATERAL}
    rng = np.random.default_rng(0)
    dot = np.zeros(len(DIST_CELLS))
    n_pairs = np.zeros(len(DIST_CELLS))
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
        near, off_all = _offsets(cam, gt.pose, uv, xyz, gt_xyz, pnp.reproj_threshold)  # what RANSAC could keep
        for key, t in _lateral_poses(cam, gt.pose, uv, xyz, gt_xyz, near, off_all, cells, pnp, rng).items():
            t_err[key].append(t)
        d, n = _correlation(uv[near], off_all[near], _cell_step(pred), rng)
        dot += d
        n_pairs += n
        ok = cells[near[cells]]
        off = off_all[ok]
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
    corr = {DIST_CELLS[i]: float(dot[i] / n_pairs[i]) if n_pairs[i] else np.nan for i in range(len(DIST_CELLS))}
    return {"t_err": t_err, "classes": classes, "corr": corr, "along": float(np.median(np.concatenate(along))),
            "across": float(np.median(np.concatenate(across))),
            "offset_px": float(np.median(np.linalg.norm(off, axis=1))), "mean_offset_px": off.mean(0).tolist()}


def _lateral_poses(cam, pose, uv_N2, xyz_N3, gt_N3, near_N, off_N2, cells, pnp, rng) -> dict[str, float]:
    """Pixselect's pose error with the cells ``near_N`` moved onto their GT depth at their offsets (``lateral``) and
    at the same offsets shuffled among them (``lateral shuffled``); the other cells as predicted."""
    out = {}
    for key, offsets_N2 in zip(LATERAL, (off_N2, _shuffled(off_N2, near_N, rng))):
        moved = xyz_N3.copy()
        moved[near_N] = unproject(cam, pose, uv_N2[near_N] + offsets_N2[near_N], project(cam, pose, gt_N3[near_N])[1])
        r = solve(uv_N2[cells], moved[cells], cam, pnp)
        out[key] = pose_error(r.pose, pose)[0] if r.pose is not None else np.inf
    return out


def _cell_step(pred) -> float:
    """The distance between two neighbouring cells (input pixels) of a prediction's grid."""
    uv = pred.uv_hw2
    return float(uv[0, 1, 0] - uv[0, 0, 0]) if uv.shape[1] > 1 else float(uv[1, 0, 1] - uv[0, 0, 1])


def _offsets(cam, pose, uv_N2, xyz_N3, gt_N3, max_px):
    """Which cells have depth and reproject within ``max_px`` under the GT pose, and every cell's offset (pixels)."""
    proj_N2, z_N = project(cam, pose, xyz_N3)
    near = np.isfinite(gt_N3).all(1) & (z_N > 1e-6)
    off = np.zeros_like(uv_N2)
    off[near] = proj_N2[near] - uv_N2[near]
    near &= np.linalg.norm(off, axis=1) <= max_px
    return near, off


def _shuffled(off_N2, near_N, rng):
    """The offsets of the cells ``near_N`` in a random order among them (the others unchanged)."""
    out = off_N2.copy()
    idx = np.flatnonzero(near_N)
    out[idx] = off_N2[rng.permutation(idx)]
    return out


def _correlation(uv_N2, off_N2, stride, rng):
    """Sums of the normalized products of two cells' (mean-free) offsets, and the pair counts, per distance bin."""
    dot, n = np.zeros(len(DIST_CELLS)), np.zeros(len(DIST_CELLS))
    if len(uv_N2) < 2:
        return dot, n
    o = off_N2 - off_N2.mean(0)
    var = (o ** 2).sum(1).mean()
    a, b = rng.integers(0, len(o), PAIRS), rng.integers(0, len(o), PAIRS)
    keep = a != b
    a, b = a[keep], b[keep]
    k = np.digitize(np.linalg.norm(uv_N2[a] - uv_N2[b], axis=1) / stride, DIST_CELLS) - 1
    np.add.at(dot, k, (o[a] * o[b]).sum(1) / max(var, 1e-12))
    np.add.at(n, k, 1)
    return dot, n


def report(stats: dict) -> str:
    """The printed form of :func:`error_anatomy`'s figures."""
    lines = [f"{key:20s}: median t {np.median(t):.3g} ({len(t)} images)" for key, t in stats["t_err"].items()]
    lines += [f"class {name:18s}: {share:6.1%} of pixselect's cells, median 3D error {e:.3g}"
              for name, (share, e) in stats["classes"].items()]
    du, dv = stats["mean_offset_px"]
    lines.append(f"cells within the RANSAC threshold at the GT pose: error along the ray {stats['along']:.3g}, across "
                 f"it {stats['across']:.3g}; reprojected {stats['offset_px']:.3g} px from the cells (mean offset "
                 f"{du:.2f}, {dv:.2f} px)")
    bins = list(stats["corr"])
    lines.append("correlation of two cells' offsets by their distance: " + ", ".join(
        f"{lo:g}-{hi:g} cells {stats['corr'][lo]:.2f}" for lo, hi in zip(bins, bins[1:] + [np.inf])))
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
