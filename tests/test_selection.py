"""Keypoint selection on hand-made heatmaps."""

import numpy as np
import pytest

from pixviz.core.selection import SelectConfig, dense_grid, nms_maxima, select


def blobs(h=40, w=60, peaks=((10, 10, 0.9), (10, 14, 0.8), (30, 40, 0.75), (20, 50, 0.6), (35, 5, 0.3))):
    yy, xx = np.mgrid[:h, :w]
    heat = np.zeros((h, w), np.float32)
    for y, x, s in peaks:
        heat = np.maximum(heat, s * np.exp(-((yy - y) ** 2 + (xx - x) ** 2) / 8.0))
    return heat


def cells(idx, w=60):
    return {(int(i) // w, int(i) % w) for i in idx}


def test_nms_radius_is_honoured():
    heat = blobs()
    # radius 2: the peaks 4 cells apart both survive; radius 5: only the stronger one.
    assert {(10, 10), (10, 14)} <= cells(np.flatnonzero(nms_maxima(heat, 2)))
    m5 = cells(np.flatnonzero(nms_maxima(heat, 5)))
    assert (10, 10) in m5 and (10, 14) not in m5
    # no two maxima closer than the radius (Chebyshev distance)
    for r in (1, 2, 3, 5):
        pts = np.array(sorted(cells(np.flatnonzero(nms_maxima(heat, r)))))
        d = np.abs(pts[:, None] - pts[None]).max(-1)
        np.fill_diagonal(d, 99)
        assert d.min() > r


def test_nms_plateau_keeps_one():
    heat = np.zeros((10, 10), np.float32)
    heat[4:6, 4:6] = 0.8
    assert nms_maxima(heat, 2).sum() == 1


def _nms_by_raster_loop(heat, radius):
    """The rule written plainly: a cell is kept when it is the maximum of its window, above 0, and no cell kept
    before it in raster order within its window has its value."""
    h, w = heat.shape
    kept = np.zeros((h, w), bool)
    for y in range(h):
        for x in range(w):
            y0, y1, x0, x1 = max(0, y - radius), y + radius + 1, max(0, x - radius), x + radius + 1
            win = heat[y0:y1, x0:x1]
            if heat[y, x] > 0 and heat[y, x] == win.max() and not (kept[y0:y1, x0:x1] & (win == heat[y, x])).any():
                kept[y, x] = True
    return kept


@pytest.mark.parametrize("levels", [0, 2, 4])
def test_nms_equals_the_plain_rule_on_plateaus(levels):
    rng = np.random.default_rng(levels)
    for _ in range(20):
        heat = rng.random(tuple(rng.integers(4, 30, 2))).astype(np.float32)
        if levels:  # few values: plateaus of every shape, touching and apart
            heat = np.round(heat * levels) / levels
        for radius in (1, 2, 3):
            np.testing.assert_array_equal(nms_maxima(heat, radius), _nms_by_raster_loop(heat, radius))


def test_pixselect_threshold_and_cap():
    heat = blobs()
    idx = select(heat, SelectConfig(strategy="pixselect", threshold=0.7, nms=2, max_kps=10))
    assert cells(idx) == {(10, 10), (10, 14), (30, 40)}
    assert list(heat.ravel()[idx]) == sorted(heat.ravel()[idx], reverse=True)  # best first
    assert len(select(heat, SelectConfig(strategy="pixselect", threshold=0.0, nms=2, max_kps=2))) == 2
    assert len(select(heat, SelectConfig(strategy="pixselect", threshold=0.95))) == 0  # nothing passes


def test_high_set_is_above_07():
    heat = blobs()
    idx = select(heat, SelectConfig(strategy="high", nms=2, max_kps=100))
    assert cells(idx) == {(10, 10), (10, 14), (30, 40)} and (heat.ravel()[idx] > 0.7).all()


def test_low_set_excludes_maxima_and_stays_near_04():
    heat = blobs()
    conf = SelectConfig(strategy="low", nms=2, max_kps=30, low_score=0.4, low_band=0.1)
    idx = select(heat, conf)
    maxima = np.flatnonzero(nms_maxima(heat, 2))
    assert len(idx) == 30 and not set(idx) & set(maxima)
    assert (np.abs(heat.ravel()[idx] - 0.4) <= 0.1).all()
    assert np.array_equal(idx, select(heat, conf))  # seeded: reproducible


def test_dense_grid_and_random():
    assert len(dense_grid(60, 80, 4800)) == 4800  # stride-8 output of a 640x480 image: every cell
    g = dense_grid(120, 160, 4800)
    assert 4500 <= len(g) <= 5100 and len(set(g)) == len(g)
    ys, xs = np.divmod(g, 160)
    assert ys.min() <= 1 and ys.max() >= 118 and xs.min() <= 1 and xs.max() >= 158  # spans the image
    heat = blobs()
    dense = select(heat, SelectConfig(strategy="dense", dense_count=600))
    assert np.array_equal(dense, select(np.zeros_like(heat), SelectConfig(strategy="dense", dense_count=600)))
    r = select(heat, SelectConfig(strategy="random", max_kps=50))
    assert len(r) == 50 == len(set(r))


def test_non_finite_heatmap_is_handled():
    heat = blobs()
    heat[0:5, 0:5] = np.nan
    idx = select(heat, SelectConfig(strategy="pixselect", threshold=0.5))
    assert np.isfinite(heat.ravel()[idx]).all() and len(idx) == 4


def test_unknown_strategy():
    with pytest.raises(ValueError):
        select(blobs(), SelectConfig(strategy="nope"))  # type: ignore[arg-type]
