"""What every Rerun logger in pixviz shares: the application id, entity paths, colours, image encoding.

Entity tree (one recording; every logger writes into it)::

    /                         ViewCoordinates RIGHT_HAND_Z_UP (static)
    /world                    Transform3D turning the scene upright (static), world axes
    /world/points             the SfM cloud (static, subsampled)
    /world/train/cameras      the train cameras: small grey frustums, one line batch (static; hover: name)
    /world/query/gt           the query's GT camera: green frustum (timeline ``query``)
    /world/query/gt/image     its image (JPEG)
    /world/query/gt/heatmap   the reliability heatmap, colour-mapped, at image size (JPEG)
    /world/query/gt/overlay   the heatmap blended over the image (JPEG)
    /world/query/gt/<S>/keypoints   slot S's keypoints (inlier green, outlier red; score on hover)
    /world/query/gt/<S>/status      a red box over the image when slot S failed
    /world/query/label        the query's name at its GT centre
    /world/query/<S>/est      slot S's estimated camera (red for A, orange for B)
    /world/query/<S>/points   its predicted 3D points, coloured like the keypoints
    /world/query/<S>/error    a line from the GT centre to the estimated one
    /world/summary/...        all queries at once (overview): GT and estimated centres, error lines
    /metrics/<quantity>/<S>   scalars over the ``query`` timeline
    /query/info               a markdown summary of the current query
    /log                      one text-log line per query (ERROR for a failure)
    /train/...                training curves and the probe image (timeline ``iteration``)

A "slot" is ``A`` (the run being inspected) or ``B`` (the strategy it is compared with).
"""

from __future__ import annotations

import cv2
import numpy as np

from pixviz.data.geometry import calibration_matrix

APP_ID = "pixviz"
QUERY_TIMELINE = "query"
TRAIN_TIMELINE = "iteration"
SLOTS = ("A", "B")
TRAIN_CAMERAS = "world/train/cameras"

GREEN = (40, 200, 60)
RED = (230, 40, 40)
ORANGE = (255, 150, 20)
BLUE = (60, 140, 255)
GREY = (150, 150, 150)
YELLOW = (250, 220, 40)
SLOT_COLORS = {"A": RED, "B": ORANGE}
SLOT_LINE_COLORS = {"A": (230, 60, 60), "B": (60, 140, 255)}

JPEG_QUALITY = 85


def jpeg(rgb_HW3: np.ndarray, quality: int = JPEG_QUALITY, *, draw_order: float | None = None):
    """An ``rr.EncodedImage`` holding ``rgb_HW3`` (uint8 RGB) as JPEG."""
    import rerun as rr  # lazy: rerun costs 765 ms at import (measured)

    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb_HW3), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg", draw_order=draw_order)


def colormap(values_hw: np.ndarray, *, vmin: float = 0.0, vmax: float = 1.0, cmap: int = cv2.COLORMAP_INFERNO,
             invalid_rgb: tuple[int, int, int] = (0, 0, 0)) -> np.ndarray:
    """Colour-map a 2D array to uint8 RGB; non-finite values get ``invalid_rgb``."""
    v = np.asarray(values_hw, dtype=np.float64)
    finite = np.isfinite(v)
    scale = max(vmax - vmin, 1e-12)
    u8 = (np.clip((np.where(finite, v, vmin) - vmin) / scale, 0, 1) * 255).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(u8, cmap), cv2.COLOR_BGR2RGB)
    rgb[~finite] = invalid_rgb
    return rgb


def heatmap_at_image_size(heatmap_hw: np.ndarray, width: int, height: int) -> np.ndarray:
    """The colour-mapped heatmap stretched over the whole image (each cell covers its block of pixels)."""
    rgb = colormap(heatmap_hw)
    return cv2.resize(rgb, (int(width), int(height)), interpolation=cv2.INTER_NEAREST)


def overlay(rgb_HW3: np.ndarray, heat_rgb_HW3: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """``heat`` blended over ``rgb`` (same size)."""
    out = rgb_HW3.astype(np.float32) * (1 - alpha) + heat_rgb_HW3.astype(np.float32) * alpha
    return np.clip(out, 0, 255).astype(np.uint8)


def keypoint_colors(inlier_mask_N: np.ndarray) -> np.ndarray:
    """(N, 3) uint8: inliers green, outliers red."""
    mask = np.asarray(inlier_mask_N, dtype=bool)
    out = np.empty((len(mask), 3), np.uint8)
    out[mask] = GREEN
    out[~mask] = RED
    return out


def camera_transform(pose):
    """``rr.Transform3D`` placing a camera entity: the pose is world-to-camera, so it maps parent to child."""
    import rerun as rr  # lazy: rerun costs 606 ms at import (measured)

    return rr.Transform3D(translation=pose.t, mat3x3=pose.R, relation=rr.TransformRelation.ChildFromParent)


def pinhole(camera, *, color, plane_distance: float | None = None, line_width: float | None = None):
    """``rr.Pinhole`` of a COLMAP camera (OpenCV axes: x right, y down, z forward)."""
    import rerun as rr  # lazy: rerun costs 516 ms at import (measured)

    return rr.Pinhole(image_from_camera=calibration_matrix(camera), resolution=[camera.width, camera.height],
                      camera_xyz=rr.ViewCoordinates.RDF, color=color, line_width=line_width,
                      image_plane_distance=plane_distance)


def fmt(x: float, digits: int = 3) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}g}"
