"""How good could selection be? PnP on oracle selections of a trained network's outputs (synthetic scenes: GT depth).

    .venv/bin/python examples/oracle_selection.py SCENE CKPT [--every 5]

For every N-th test image, three sets of the network's own cells go to the same PnP (OpenCV, 4 px): the cells that
hold the image's visible SfM points (what a perfect heatmap would pick), the 200 cells of least GT coordinate error,
and all cells (dense). Prints the median translation error of each and the median coordinate error of the cells.
"""

import argparse

import numpy as np

from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig, solve
from pixviz.data.geometry import pose_error
from pixviz.data.scene import Scene, load_scene
from pixviz.train.coord_eval import cell_ground_truth, visible_points

KEYS = ("SfM cells", "best 200", "dense")


def oracle_selection(scene: Scene, loc: Localizer, names: list[str]) -> dict[str, dict[str, list[float]]]:
    """Per key of :data:`KEYS`, per image of ``names`` (through ``loc``: a trained network's localizer, or an
    oracle's): ``t_err``, the translation error of PnP on those cells (inf where it found no pose), and
    ``c_err``, the median GT coordinate error of the cells (NaN where none has a GT depth)."""
    t_err: dict[str, list[float]] = {k: [] for k in KEYS}
    c_err: dict[str, list[float]] = {k: [] for k in KEYS}
    for name in names:
        pred, gt, cam = loc.prediction(name), loc.ground_truth(name), scene.camera(name)
        uv = pred.uv_hw2.reshape(-1, 2).astype(np.float64)
        xyz = pred.coords_hw3.reshape(-1, 3).astype(np.float64)
        err = np.linalg.norm(xyz - cell_ground_truth(scene, name, uv, gt.depth_HW), axis=1)
        err[~np.isfinite(err)] = np.inf  # no depth (sky): never among the least-error cells
        H, W = gt.depth_HW.shape
        h, w = pred.heatmap_hw.shape
        vis = visible_points(scene, name, gt.depth_HW)
        sfm = np.unique(np.floor(vis[:, 1] * h / H).astype(int) * w + np.floor(vis[:, 0] * w / W).astype(int))
        for key, cells in zip(KEYS, (sfm, np.argsort(err)[:200], np.arange(len(uv)))):
            r = solve(uv[cells], xyz[cells], cam, PnPConfig(backend="opencv", reproj_threshold=4.0))
            t_err[key].append(pose_error(r.pose, gt.pose)[0] if r.pose is not None else np.inf)
            finite = err[cells][np.isfinite(err[cells])]
            c_err[key].append(float(np.median(finite)) if len(finite) else np.nan)
    return {k: {"t_err": t_err[k], "c_err": c_err[k]} for k in KEYS}


def report(stats: dict[str, dict[str, list[float]]]) -> str:
    """The printed form of :func:`oracle_selection`'s figures: medians over the images."""
    return "\n".join(f"{key:10s}: median t {np.median(s['t_err']):.3g}, median coordinate error of the cells "
                     f"{np.nanmedian(s['c_err']):.3g} ({len(s['t_err'])} images)" for key, s in stats.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("ckpt")
    ap.add_argument("--every", type=int, default=5, help="use every N-th test image")
    args = ap.parse_args()
    scene = load_scene(args.scene)
    model, _ = load_checkpoint(args.ckpt, scene=scene)
    print(report(oracle_selection(scene, Localizer(scene, model), scene.test_names[::args.every])))


if __name__ == "__main__":
    main()
