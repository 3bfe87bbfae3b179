"""Colours: the error colour scale of the test frustums (with its legend) and the fixed colours of the viewer."""

from __future__ import annotations

import numpy as np

GT = (40, 200, 60)          # the selected query's ground truth
EST_A = (230, 40, 40)       # its estimate, settings A
EST_B = (30, 110, 255)      # its estimate, settings B (compare mode)
TRAIN = (150, 150, 150)     # train cameras
FAILED = (20, 20, 20)       # a test query that failed (drawn at its GT pose)
PENDING = (215, 215, 215)   # a test query not localized yet
INLIER = (0, 190, 255)      # predicted 3D keypoints that PnP kept
OUTLIER = (255, 0, 200)     # and those it rejected
INLIER_B = (255, 220, 0)
OUTLIER_B = (140, 80, 0)

# Translation error relative to the scene extent, log scale: 0.1 % (dark blue) .. 10 % (yellow) of the extent.
REL_LO, REL_HI = 1e-3, 1e-1
# A plasma-like ramp (dark blue -> purple -> orange -> yellow): distinct from the GT green and estimate red.
_STOPS = np.array([[25, 20, 150], [150, 40, 165], [245, 130, 45], [250, 235, 40]], dtype=np.float64)


def error_unit(t_err: float, extent: float) -> float:
    """Position of ``t_err`` on the colour scale, in [0, 1] (1 beyond the scale)."""
    if not np.isfinite(t_err) or extent <= 0:
        return 1.0
    rel = max(t_err / extent, REL_LO)
    return float(np.clip(np.log10(rel / REL_LO) / np.log10(REL_HI / REL_LO), 0.0, 1.0))


def ramp(u: float) -> tuple[int, int, int]:
    """The error ramp at ``u`` in [0, 1] (0: small error)."""
    x = float(np.clip(u, 0, 1)) * (len(_STOPS) - 1)
    i = min(int(x), len(_STOPS) - 2)
    c = _STOPS[i] + (x - i) * (_STOPS[i + 1] - _STOPS[i])
    return int(c[0]), int(c[1]), int(c[2])


def error_color(t_err: float, extent: float, *, ok: bool = True) -> tuple[int, int, int]:
    return FAILED if not ok or not np.isfinite(t_err) else ramp(error_unit(t_err, extent))


def _css(c) -> str:
    return f"rgb({c[0]},{c[1]},{c[2]})"


def legend_html(extent: float) -> str:
    """The colour scale of the test frustums and the meaning of the other colours, as HTML."""
    stops = ", ".join(_css(ramp(u)) for u in np.linspace(0, 1, 5))
    ticks = [REL_LO, 1e-2, REL_HI]
    labels = "".join(
        f'<span style="position:absolute;left:{100 * k / (len(ticks) - 1):.0f}%;transform:translateX(-{50 * k:.0f}%)">'
        f"{100 * t:g}% ({t * extent:.3g})</span>" for k, t in enumerate(ticks))
    swatch = lambda c, text: (f'<span style="display:inline-block;width:10px;height:10px;background:{_css(c)};'  # noqa: E731
                              f'margin:0 3px 0 8px"></span>{text}')
    return (
        '<div style="font-size:0.75em;padding:2px 8px 6px 8px" id="pixviz-legend">'
        "<div>test frustums: translation error / scene extent (log)</div>"
        f'<div style="height:10px;border-radius:3px;background:linear-gradient(to right, {stops})"></div>'
        f'<div style="position:relative;height:1.2em">{labels}</div>'
        f"<div>{swatch(FAILED, 'failed')}{swatch(TRAIN, 'train')}{swatch(GT, 'GT')}{swatch(EST_A, 'est. A')}"
        f"{swatch(EST_B, 'est. B')}</div>"
        f"<div>{swatch(INLIER, 'inlier 3D kp')}{swatch(OUTLIER, 'outlier 3D kp')}</div>"
        "</div>"
    )
