"""Does the heatmap rank coordinate accuracy? Score against GT coordinate error (synthetic scenes: GT depth).

    .venv/bin/python examples/score_vs_error.py SCENE CKPT [--every 2]

For every N-th test image: the Spearman correlation of the heatmap score with the coordinate error over the cells
with a GT depth, the median coordinate error of the `high` and `low` sets (default settings), how far the `low`
cells lie from the nearest `high` cell (Chebyshev distance in output cells), and the median error per score band.
The paper's set 1 beats set 2 only if the score keeps ranking accuracy above the reliable/unreliable split.
"""

import argparse

import numpy as np
from scipy.stats import spearmanr

from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.selection import SelectConfig, select
from pixviz.data.scene import Scene, load_scene
from pixviz.train.coord_eval import cell_ground_truth

BANDS = (0.0, 0.2, 0.4, 0.6, 0.7, 0.8, 1.0)


def score_vs_error(scene: Scene, loc: Localizer, names: list[str]) -> dict:
    """The figures :func:`main` prints, for the test images ``names`` of ``scene`` through ``loc`` (any localizer:
    a trained network's, or an oracle's).

    Returns:
        ``n_images``; ``rho``, the median over images of Spearman(score, coordinate error); ``err_high``,
        ``err_low``, the medians over images of the ``high`` and ``low`` sets' median coordinate error; ``dist``,
        the median distance of the low cells to the nearest high cell; ``bands``: ``(lo, hi, cells, median
        coordinate error)`` per score band (NaN where a value has no data).
    """
    rho, err_high, err_low, dist = [], [], [], []
    band_err: list[list[np.ndarray]] = [[] for _ in BANDS[1:]]
    upper = np.r_[BANDS[1:-1], np.inf]  # band upper edges; the last band holds score 1.0
    for name in names:
        pred, gt = loc.prediction(name), loc.ground_truth(name)
        w = pred.heatmap_hw.shape[1]
        uv = pred.uv_hw2.reshape(-1, 2).astype(np.float64)
        err = np.linalg.norm(pred.coords_hw3.reshape(-1, 3) - cell_ground_truth(scene, name, uv, gt.depth_HW), axis=1)
        score = pred.heatmap_hw.ravel()
        has_depth = np.isfinite(err)
        if has_depth.sum() > 2:
            rho.append(spearmanr(score[has_depth], err[has_depth]).statistic)
        high = select(pred.heatmap_hw, SelectConfig(strategy="high"))
        low = select(pred.heatmap_hw, SelectConfig(strategy="low"))
        for cells, out in ((high, err_high), (low, err_low)):
            if np.isfinite(err[cells]).any():
                out.append(np.nanmedian(err[cells]))
        if len(high) and len(low):
            (r_hi, c_hi), (r_lo, c_lo) = np.divmod(high, w), np.divmod(low, w)
            cheb = np.maximum(np.abs(r_lo[:, None] - r_hi[None]), np.abs(c_lo[:, None] - c_hi[None]))
            dist.append(np.median(cheb.min(axis=1)))
        for i, (lo_edge, hi_edge) in enumerate(zip(BANDS[:-1], upper)):
            band_err[i].append(err[has_depth & (score >= lo_edge) & (score < hi_edge)])

    def med(x) -> float:
        return float(np.median(x)) if len(x) else float("nan")

    bands = []
    for i, errs in enumerate(band_err):
        e = np.concatenate(errs) if errs else np.zeros(0)
        bands.append((BANDS[i], BANDS[i + 1], len(e), med(e)))
    return {"n_images": len(names), "rho": med(rho), "err_high": med(err_high), "err_low": med(err_low),
            "dist": med(dist), "bands": bands}


def report(stats: dict) -> str:
    """The printed form of :func:`score_vs_error`'s figures."""
    lines = [f"{stats['n_images']} images",
             f"Spearman(score, coordinate error), median over images: {stats['rho']:.3f}",
             f"median coordinate error: high {stats['err_high']:.3g}, low {stats['err_low']:.3g}",
             f"low cells' median distance to the nearest high cell: {stats['dist']:.2f} cells"]
    last = len(stats["bands"]) - 1
    for i, (lo, hi, n, m) in enumerate(stats["bands"]):
        lines.append(f"score [{lo:.1f}, {hi:.1f}{']' if i == last else ')'}: {n:6d} cells, median coordinate error "
                     f"{m:.3g}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("ckpt")
    ap.add_argument("--every", type=int, default=2, help="use every N-th test image")
    args = ap.parse_args()
    scene = load_scene(args.scene)
    model, _ = load_checkpoint(args.ckpt, scene=scene)
    print(report(score_vs_error(scene, Localizer(scene, model), scene.test_names[::args.every])))


if __name__ == "__main__":
    main()
