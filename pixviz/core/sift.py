"""The classical anchor: structure-based localization with SIFT 2D-3D matching against the map.

The map's 3D points carry the SIFT descriptors of their observations, read from the mapping database that
``pixviz map`` keeps (``SCENE/database.db``). A query's SIFT features (pycolmap's extractor, the mapping settings;
or OpenCV's, whose descriptors are COLMAP's once root-normalized: see :func:`opencv_sift`) are matched to them with
approximate nearest neighbours (FLANN k-d trees) and Lowe's ratio test, and the 2D-3D matches go to the same PnP
backends as the learned strategies.
"""

from __future__ import annotations

import logging
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import pycolmap

from pixviz.data.sfm import DATABASE_NAME, MapConfig, read_only_database
from pixviz.util.errors import PixvizError

_logger = logging.getLogger(__name__)

Extractor = Literal["colmap", "opencv"]
# OpenCV's contrast threshold that equals COLMAP's: COLMAP keeps DoG extrema above peak_threshold / octave
# resolution = 0.02 / 3, OpenCV above contrastThreshold / nOctaveLayers (3). 1817 keypoints per default-scene query
# against COLMAP's 1961, where OpenCV's default 0.04 found 1047.
OPENCV_CONTRAST = 0.02


@dataclass(frozen=True)
class SiftConfig:
    ratio: float = 0.8
    max_features: int = 8192
    flann_checks: int = 64


@dataclass
class SiftMap:
    """All observation descriptors of the map's points (and, for the XFeat map, which image and position each row
    observes: what a query's matches are aligned to, :mod:`pixviz.core.patch_align`)."""

    descriptors_MD: np.ndarray  # float32, one row per observation
    point_ids_M: np.ndarray
    xyz_M3: np.ndarray
    image_ids_M: np.ndarray | None = None
    uv_M2: np.ndarray | None = None

    @property
    def nbytes_uint8(self) -> int:
        """What the descriptors take on disk as COLMAP stores them (uint8)."""
        return int(self.descriptors_MD.shape[0] * self.descriptors_MD.shape[1])


def _descriptors(con: sqlite3.Connection, image_id: int, db_path: Path) -> np.ndarray | None:
    """The image's SIFT descriptors, ``(rows, 128)`` uint8 as COLMAP stores them; None when it has none."""
    row = con.execute("SELECT rows, cols, data FROM descriptors WHERE image_id = ?", (int(image_id),)).fetchone()
    if row is None or not row[0]:
        return None
    rows, cols, data = row
    if cols != 128 or len(data) != rows * cols:
        raise PixvizError(f"descriptors of image {image_id} are not 128-d uint8 SIFT ({rows} x {cols}, "
                          f"{len(data)} bytes)", path=db_path)
    return np.frombuffer(data, np.uint8).reshape(rows, cols)


def load_sift_map(scene) -> SiftMap:
    """Read the descriptors of every observation of every 3D point from ``SCENE/database.db``.

    Raises:
        PixvizError: when the scene has no mapping database (run ``pixviz map`` first).
    """
    db_path = scene.root / DATABASE_NAME
    if not db_path.is_file():
        raise PixvizError("no mapping database (database.db): run `pixviz map` on the scene first", path=db_path)
    descs, pids = [], []
    with read_only_database(db_path) as con:
        for name in scene.train_names:
            img = scene.image(name)
            idx = np.array([k for k, p in enumerate(img.points2D) if p.has_point3D()], dtype=np.int64)
            d = _descriptors(con, img.image_id, db_path) if len(idx) else None
            if d is None:
                continue
            if len(d) < len(img.points2D):
                raise PixvizError(f"database descriptors of {name} do not match the model; re-run `pixviz map`",
                                  path=db_path)
            descs.append(d[idx])
            pids.append(np.array([img.points2D[int(k)].point3D_id for k in idx], dtype=np.int64))
    if not descs:
        raise PixvizError("the map has no 3D points with descriptors", path=db_path)
    point_ids = np.concatenate(pids)
    xyz = np.array([scene.reconstruction.points3D[int(i)].xyz for i in point_ids])
    return SiftMap(np.concatenate(descs).astype(np.float32), point_ids, xyz)


class MapMatcher:
    """Matches a query's descriptors to every observation of a map's points (a :class:`SiftMap`, SIFT's or another
    descriptor's): FLANN's k-d trees, Lowe's ratio test, one match per 3D point."""

    def __init__(self, sift_map: SiftMap, conf: SiftConfig = SiftConfig()) -> None:
        self.map = sift_map
        self.conf = conf
        self._flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": conf.flann_checks})
        self._flann.add([np.ascontiguousarray(sift_map.descriptors_MD, np.float32)])
        # FLANN's randomized k-d trees draw from OpenCV's global RNG: seeded, so that a map's matches do not depend
        # on what ran before in the process (they did: a test passed or failed with the order of the tests).
        cv2.setRNGSeed(0)
        self._flann.train()

    def match_features(self, uv_N2: np.ndarray, desc_ND: np.ndarray, *, extract_ms: float = 0.0,
                       feature_idx_N: np.ndarray | None = None) -> dict[str, np.ndarray | float]:
        """2D-3D matches of features extracted already (``feature_idx_N``: their indices among the image's).

        Returns:
            ``uv_N2``, ``xyz_N3``, ``point_ids_N``, ``scores_N`` (1 - ratio), ``feature_idx_N``, and
            ``extract_ms``, ``match_ms``.
        """
        t1 = time.perf_counter()
        keep_q, keep_m, score = [], [], []
        if len(desc_ND) and len(self.map.descriptors_MD) >= 2:
            for m in self._flann.knnMatch(np.ascontiguousarray(desc_ND, dtype=np.float32), k=2):
                if len(m) == 2 and m[0].distance < self.conf.ratio * m[1].distance:
                    keep_q.append(m[0].queryIdx)
                    keep_m.append(m[0].trainIdx)
                    score.append(1.0 - m[0].distance / max(m[1].distance, 1e-9))
        q, mi = np.array(keep_q, dtype=np.int64), np.array(keep_m, dtype=np.int64)
        q, mi, score = one_per_point(q, mi, np.array(score, dtype=np.float64), self.map.point_ids_M)
        t2 = time.perf_counter()
        idx = q if feature_idx_N is None else np.asarray(feature_idx_N, dtype=np.int64)[q]
        return {"uv_N2": uv_N2[q] if len(q) else np.zeros((0, 2)),
                "xyz_N3": self.map.xyz_M3[mi] if len(mi) else np.zeros((0, 3)),
                "point_ids_N": self.map.point_ids_M[mi] if len(mi) else np.zeros(0, np.int64),
                "scores_N": score, "feature_idx_N": idx, "extract_ms": extract_ms, "match_ms": (t2 - t1) * 1e3}


class SiftMatcher(MapMatcher):
    """Extracts SIFT on a query image and matches it to a :class:`SiftMap`."""

    def __init__(self, sift_map: SiftMap, conf: SiftConfig = SiftConfig(), map_conf: MapConfig | None = None) -> None:
        super().__init__(sift_map, conf)
        self.max_size = (map_conf or MapConfig()).max_image_size
        pycolmap.logging.minloglevel = 2  # no glog chatter on stderr
        self._extractors: dict[int, Any] = {}

    def _extractor(self, first_octave: int):
        if first_octave not in self._extractors:
            opts = pycolmap.FeatureExtractionOptions()
            opts.sift.max_num_features = self.conf.max_features
            opts.sift.first_octave = int(first_octave)
            opts.num_threads = 1
            self._extractors[first_octave] = pycolmap.FeatureExtractor.create(opts, device=pycolmap.Device.cpu)
        return self._extractors[first_octave]

    def features(self, rgb_HW3: np.ndarray, *, max_size: int | None = None, first_octave: int = -1,
                 extractor: Extractor = "colmap", mask_HW: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints (N, 2) in pixels of the given image (COLMAP convention) and descriptors (N, 128) float32.

        Args:
            max_size: The image is downscaled so that its longer side is at most this (COLMAP's ``max_image_size``;
                default: the mapping's, 1600); keypoints are scaled back.
            first_octave: COLMAP's first octave: -1 (its default, as mapping) doubles the image first; 0 does not.
                OpenCV's extractor always starts at -1.
            extractor: ``colmap`` (pycolmap's, as the map was made) or ``opencv`` (:func:`opencv_sift`, faster).
            mask_HW: Only keypoints where this (image-sized) mask is non-zero: OpenCV then computes descriptors for
                those only; COLMAP's extractor has no mask, its keypoints are filtered afterwards.
        """
        gray = cv2.cvtColor(rgb_HW3, cv2.COLOR_RGB2GRAY)
        limit = self.max_size if max_size is None else int(max_size)
        scale = min(1.0, limit / max(gray.shape))
        mask = None if mask_HW is None else np.ascontiguousarray(mask_HW, dtype=np.uint8)
        if scale < 1.0:
            size = (max(1, round(gray.shape[1] * scale)), max(1, round(gray.shape[0] * scale)))
            sx, sy = gray.shape[1] / size[0], gray.shape[0] / size[1]
            gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
            mask = None if mask is None else cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
        else:
            sx = sy = 1.0
        if extractor == "opencv":
            uv, desc = opencv_sift(gray, max_features=self.conf.max_features, mask_HW=mask)
        else:
            kps, desc = self._extractor(first_octave).extract_from_uint8_array(np.ascontiguousarray(gray))
            uv = np.array([[k.x, k.y] for k in kps], dtype=np.float64).reshape(-1, 2)
            desc = np.asarray(desc.data, dtype=np.float32).reshape(-1, 128)
            if mask is not None:
                px = np.clip(np.floor(uv).astype(np.int64), 0, [mask.shape[1] - 1, mask.shape[0] - 1])
                inside = mask[px[:, 1], px[:, 0]] > 0
                uv, desc = uv[inside], desc[inside]
        return uv * [sx, sy], desc

    def match(self, rgb_HW3: np.ndarray) -> dict[str, np.ndarray | float]:
        """2D-3D matches of a query image.

        Returns:
            ``uv_N2``, ``xyz_N3``, ``point_ids_N``, ``scores_N`` (1 - ratio), ``feature_idx_N``, and
            ``extract_ms``, ``match_ms``.
        """
        t0 = time.perf_counter()
        uv, desc = self.features(rgb_HW3)
        return self.match_features(uv, desc, extract_ms=(time.perf_counter() - t0) * 1e3)


def opencv_sift(gray_HW: np.ndarray, *, max_features: int = 8192, mask_HW: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's SIFT with descriptors in COLMAP's convention: keypoints (N, 2) in COLMAP's pixel convention (+0.5)
    and descriptors (N, 128) float32 on COLMAP's uint8 scale.

    The two descriptors share the layout and the orientation convention; COLMAP root-normalizes (``L1_ROOT``:
    L1-normalize, square root) and stores ``min(255, round(512 x))``. Computed at COLMAP's own keypoints, OpenCV's
    descriptors so converted have a median cosine of 0.997 with COLMAP's (tests/test_sift.py checks the
    agreement through matching). A mask (non-zero: wanted) drops keypoints before their descriptors are computed.
    About 4x faster than COLMAP's on 640 x 480 frames (docs/guided.md, "OpenCV's SIFT is COLMAP's SIFT").
    """
    sift = cv2.SIFT_create(nfeatures=int(max_features), contrastThreshold=OPENCV_CONTRAST, enable_precise_upscale=True)
    kps, desc = sift.detectAndCompute(np.ascontiguousarray(gray_HW), mask_HW)
    if desc is None or not len(kps):
        return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
    uv = np.array([k.pt for k in kps], dtype=np.float64) + 0.5
    d = desc.astype(np.float64)
    d = np.sqrt(d / np.maximum(d.sum(1, keepdims=True), 1e-12))
    return uv, np.minimum(np.round(512.0 * d), 255.0).astype(np.float32)


def one_per_point(q_K: np.ndarray, m_K: np.ndarray, score_K: np.ndarray, point_ids_M: np.ndarray):
    """Matches (query feature, map observation, score) with one match per 3D point: the most distinctive."""
    if not len(q_K):
        return q_K, m_K, score_K
    order = np.argsort(-score_K, kind="stable")
    _, first = np.unique(point_ids_M[m_K[order]], return_index=True)
    sel = order[np.sort(first)]
    return q_K[sel], m_K[sel], score_K[sel]
