"""The 2D panel: the query image, the predicted heatmap over it (with an opacity), and the selected keypoints
(inliers and outliers), composed with OpenCV into one image for ``gui.add_image``."""

from __future__ import annotations

import cv2
import numpy as np

from pixviz.core.prediction import Prediction
from pixviz.core.result import QueryResult

DISPLAY_WIDTH = 560
_INLIER = (0, 190, 255)
_OUTLIER = (255, 0, 200)
_DROPPED = (150, 150, 150)
_KEPT = (255, 255, 255)


def _draw_detections(img: np.ndarray, features: dict, scale: float) -> None:
    """guided: every SIFT keypoint as a dot, grey where the heatmap dropped it, white where it kept it (the matched
    ones get their inlier/outlier marks on top)."""
    uv = np.round(features["uv_F2"] * scale - 0.5).astype(int)
    for (x, y), kept in zip(uv, features["kept_F"]):
        cv2.circle(img, (int(x), int(y)), 1, _KEPT if kept else _DROPPED, -1)


def heatmap_layer(pred: Prediction, size_wh: tuple[int, int], scale: float) -> np.ndarray:
    """The heatmap colour-mapped (inferno) and warped onto the displayed image (cell centres at ``uv_hw2``)."""
    heat = np.nan_to_num(np.clip(pred.heatmap_hw, 0, 1), nan=0.0)
    h, w = heat.shape
    uv = pred.uv_hw2
    # Affine map from cell index (j, i) to the displayed image's pixel (OpenCV convention: centres at integers).
    ax = (uv[0, -1, 0] - uv[0, 0, 0]) / max(w - 1, 1) if w > 1 else 1.0
    ay = (uv[-1, 0, 1] - uv[0, 0, 1]) / max(h - 1, 1) if h > 1 else 1.0
    M = np.array([[ax * scale, 0, uv[0, 0, 0] * scale - 0.5], [0, ay * scale, uv[0, 0, 1] * scale - 0.5]], np.float64)
    colored = cv2.applyColorMap((heat * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)[..., ::-1]
    return cv2.warpAffine(colored, M, size_wh, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def compose(rgb: np.ndarray, pred: Prediction | None, result: QueryResult | None, *, opacity: float = 0.5,
            show_keypoints: bool = True, title: str = "", width: int = DISPLAY_WIDTH,
            cache: dict | None = None) -> np.ndarray:
    """The panel image (RGB uint8, ``width`` pixels wide).

    Args:
        rgb: The query image at its original size.
        pred: Network outputs (None for strategies without a heatmap: then only the image and keypoints).
        result: The localization result whose keypoints are drawn (inliers cyan, outliers magenta; for ``guided``
            also every SIFT keypoint, white where the heatmap kept it, grey where it dropped it).
        opacity: Heatmap opacity in [0, 1].
        title: A line of text drawn on a dark band at the top.
        cache: A dict reused between calls to keep the resized image and heatmap layer of the same query.
    """
    H, W = rgb.shape[:2]
    scale = width / W
    size = (width, max(1, round(H * scale)))
    key = (id(rgb), id(pred), width)
    if cache is not None and cache.get("key") == key:
        base, layer = cache["base"], cache["layer"]
    else:
        base = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
        layer = heatmap_layer(pred, size, scale) if pred is not None else None
        if cache is not None:
            cache.update(key=key, refs=(rgb, pred), base=base, layer=layer)
    opacity = float(np.clip(opacity, 0.0, 1.0))
    if layer is not None and opacity > 0:
        img = cv2.addWeighted(base, 1.0 - opacity, layer, opacity, 0.0)
    else:
        img = base.copy()
    if result is not None and show_keypoints and result.features is not None:
        _draw_detections(img, result.features, scale)
    if result is not None and show_keypoints and len(result.uv_N2):
        uv = result.uv_N2 * scale - 0.5
        mask = result.inlier_mask_N if len(result.inlier_mask_N) == len(uv) else np.zeros(len(uv), bool)
        r = max(2, round(width / 200))
        for (x, y), inl in zip(np.round(uv).astype(int), mask):
            if inl:
                cv2.circle(img, (int(x), int(y)), r, _INLIER, 1, cv2.LINE_AA)
            else:
                cv2.drawMarker(img, (int(x), int(y)), _OUTLIER, cv2.MARKER_TILTED_CROSS, 2 * r, 1, cv2.LINE_AA)
    if title:
        band = max(16, size[1] // 14)
        img[:band] = (img[:band] * 0.35).astype(np.uint8)
        cv2.putText(img, title, (6, int(band * 0.72)), cv2.FONT_HERSHEY_SIMPLEX, band / 36, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return img
