"""Probe: pixviz.core.cell_align on pixselect's cells, 1-3 passes, with settings from the command line.

    .venv/bin/python examples/probes/cell_align_check.py SCENE CKPT EVERY [key=value ...]
"""
from __future__ import annotations

import sys
import time

import numpy as np

from pixviz.core.cell_align import CellAlignConfig, align_cells
from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.patch_align import TrainImages, to_gray
from pixviz.core.pnp import PnPConfig, solve
from pixviz.core.selection import SelectConfig
from pixviz.core.strategies import pnp_for
from pixviz.data.geometry import pose_error
from pixviz.data.scene import load_scene


def main() -> None:
    scene = load_scene(sys.argv[1])
    model, _ = load_checkpoint(sys.argv[2])
    every = int(sys.argv[3])
    kw = dict(a.split("=") for a in sys.argv[4:])
    inliers_only = kw.pop("inliers", "0") == "1"
    strategy = kw.pop("strategy", "pixselect")
    conf = CellAlignConfig(**{k: type(getattr(CellAlignConfig(), k))(v) for k, v in kw.items()})
    loc, train = Localizer(scene, model), TrainImages(scene)
    sel = SelectConfig(strategy=strategy, cell_align=False)
    pnp, tight = pnp_for(sel.strategy, PnPConfig()), pnp_for("guided", PnPConfig())
    t = {k: [] for k in ("plain", "localizer", "pass1", "pass2", "pass3")}
    ms, frac = [], []
    for name in scene.test_names[::every]:
        r = loc.localize(name, sel, pnp)
        gt, cam = scene.pose(name), scene.camera(name)
        t["plain"].append(r.t_err if r.pose is not None else np.inf)
        t["localizer"].append(loc.localize(name, SelectConfig(strategy=strategy), PnPConfig()).t_err)
        pose, gray = r.pose, to_gray(scene.load_rgb(name))
        for key in ("pass1", "pass2", "pass3"):
            if pose is None:
                t[key].append(np.inf)
                continue
            t0 = time.perf_counter()
            keep = r.inlier_mask_N if inliers_only and key == "pass1" else np.ones(len(r.uv_N2), bool)
            xyz, ok = align_cells(train, gray, cam, pose, r.uv_N2[keep], r.xyz_N3[keep], conf)
            res = solve(r.uv_N2[keep], xyz, cam, tight)
            ms.append((time.perf_counter() - t0) * 1e3)
            frac.append(ok.mean())
            t[key].append(pose_error(res.pose, gt)[0] if res.pose is not None else np.inf)
            pose = res.pose
    print(conf, "inliers_only", inliers_only, strategy)
    print("  ".join(f"{k} {np.median(v):.4g}" for k, v in t.items()),
          f"| pass ms {np.median(ms):.1f} aligned {np.median(frac):.2f}")


if __name__ == "__main__":
    main()
