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
from pixviz.data.scene import load_scene
from pixviz.train.coord_eval import cell_ground_truth, visible_points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("ckpt")
    ap.add_argument("--every", type=int, default=5, help="use every N-th test image")
    args = ap.parse_args()
    scene = load_scene(args.scene)
    model, _ = load_checkpoint(args.ckpt, scene=scene)
    loc = Localizer(scene, model)
    t_err: dict[str, list[float]] = {"SfM cells": [], "best 200": [], "dense": []}
    c_err: dict[str, list[float]] = {k: [] for k in t_err}
    for name in scene.test_names[::args.every]:
        pred, gt, cam = loc.prediction(name), loc.ground_truth(name), scene.camera(name)
        uv = pred.uv_hw2.reshape(-1, 2).astype(np.float64)
        xyz = pred.coords_hw3.reshape(-1, 3).astype(np.float64)
        err = np.linalg.norm(xyz - cell_ground_truth(scene, name, uv, gt.depth_HW), axis=1)
        err[~np.isfinite(err)] = np.inf  # no depth (sky): never among the least-error cells
        H, W = gt.depth_HW.shape
        h, w = pred.heatmap_hw.shape
        vis = visible_points(scene, name, gt.depth_HW)
        sfm = np.unique(np.floor(vis[:, 1] * h / H).astype(int) * w + np.floor(vis[:, 0] * w / W).astype(int))
        for key, cells in (("SfM cells", sfm), ("best 200", np.argsort(err)[:200]), ("dense", np.arange(len(uv)))):
            r = solve(uv[cells], xyz[cells], cam, PnPConfig())
            t_err[key].append(pose_error(r.pose, gt.pose)[0] if r.pose is not None else np.inf)
            finite = err[cells][np.isfinite(err[cells])]
            c_err[key].append(float(np.median(finite)) if len(finite) else np.nan)
    n = len(t_err["dense"])
    for key in t_err:
        print(f"{key:10s}: median t {np.median(t_err[key]):.3g}, median coordinate error of the cells "
              f"{np.nanmedian(c_err[key]):.3g} ({n} images)")


if __name__ == "__main__":
    main()
