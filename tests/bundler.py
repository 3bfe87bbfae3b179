"""A reader for Bundler v0.3 ``bundle.out`` (test data only: the real 2D-3D correspondences of bundler_kermit)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from pixviz.data.geometry import Pose

# Bundler cameras look down -z with y up; OpenCV's look down +z with y down.
_FLIP = np.diag([1.0, -1.0, -1.0])


@dataclass
class BundlerView:
    camera: pycolmap.Camera
    pose: Pose  # world-to-camera, OpenCV axes
    uv_N2: np.ndarray  # pixel coordinates, COLMAP convention
    xyz_N3: np.ndarray


def read_bundle(path: Path, width: int = 640, height: int = 480) -> dict[int, BundlerView]:
    tok = path.read_text().split("\n", 1)[1].split()
    vals = iter(tok)
    n_cams, n_pts = int(next(vals)), int(next(vals))
    cams = []
    for _ in range(n_cams):
        f, k1, k2 = (float(next(vals)) for _ in range(3))
        R = np.array([float(next(vals)) for _ in range(9)]).reshape(3, 3)
        t = np.array([float(next(vals)) for _ in range(3)])
        cams.append((f, k1, k2, R, t))
    obs: dict[int, list] = {}
    for _ in range(n_pts):
        xyz = np.array([float(next(vals)) for _ in range(3)])
        [next(vals) for _ in range(3)]  # colour
        for _ in range(int(next(vals))):
            cam, _key, x, y = int(next(vals)), next(vals), float(next(vals)), float(next(vals))
            obs.setdefault(cam, []).append((width / 2 + x, height / 2 - y, *xyz))
    views = {}
    for i, (f, k1, k2, R, t) in enumerate(cams):
        if f == 0 or i not in obs:
            continue  # unregistered
        camera = pycolmap.Camera(model="RADIAL", width=width, height=height, params=[f, width / 2, height / 2, k1, k2])
        o = np.array(obs[i])
        views[i] = BundlerView(camera, Pose(_FLIP @ R, _FLIP @ t), o[:, :2], o[:, 2:])
    return views
