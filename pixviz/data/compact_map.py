"""A mapped scene's 3D points in a few MB: positions, colours and tracks, without keypoints or descriptors.

``pixviz demo`` ships one for the default synthetic scene (``examples/default_map.npz``): a fresh machine then
renders the images and runs SIFT (the ``sift`` strategy needs the descriptors) but skips the matching and the
triangulation (83 + 11 s of the 5.5 min generation on this project's 2 cores, measured idle).

The file (``.npz``) holds the train images' ``scene_fingerprint`` (:meth:`Scene.fingerprint`: names, poses,
cameras) and, per point, ``xyz_P3`` and ``rgb_P3``; per observation, the point's row (``track_point_T``), the image id
(``track_image_T``), the keypoint's index in that image (``track_point2D_T``) and its position (``track_uv_T2``,
COLMAP's pixel convention). Loading finds each observation among the keypoints SIFT finds now: at its stored index
when that keypoint lies within :data:`MATCH_PX` of the stored position, else the nearest keypoint within
:data:`REFIND_PX` (another CPU's arithmetic moves some keypoints by a fraction of a pixel, and one keypoint more or
less shifts every later index of that image). SIFT puts keypoints of several orientations at one position; an
observation re-found at the other orientation's keypoint is still the same pixel. Each keypoint serves one
observation (the first to claim it). Observations not found are dropped, then points left with fewer than two; when
fewer than :data:`MIN_FOUND` of the observations are found, the file does not fit these images and the caller maps
from scratch.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from pixviz.data.scene import load_scene
from pixviz.util.arrays import check_array, load_npz
from pixviz.util.atomic_io import atomic_write
from pixviz.util.errors import PixvizError

FORMAT_VERSION = 1
MATCH_PX = 0.05
REFIND_PX = 0.5
MIN_FOUND = 0.9
_CANDIDATES = 4
_ARRAYS = ("xyz_P3", "rgb_P3", "track_point_T", "track_image_T", "track_point2D_T", "track_uv_T2")


@dataclass
class CompactMap:
    scene_fingerprint: str
    xyz_P3: np.ndarray
    rgb_P3: np.ndarray
    track_point_T: np.ndarray
    track_image_T: np.ndarray
    track_point2D_T: np.ndarray
    track_uv_T2: np.ndarray

    @property
    def n_points(self) -> int:
        return len(self.xyz_P3)


def from_reconstruction(rec: pycolmap.Reconstruction, scene_fingerprint: str) -> CompactMap:
    """The points of ``rec`` (in id order) with their tracks."""
    ids = sorted(rec.points3D)
    rows, images, idx, uv = [], [], [], []
    for row, pid in enumerate(ids):
        for el in rec.points3D[pid].track.elements:
            rows.append(row)
            images.append(el.image_id)
            idx.append(el.point2D_idx)
            uv.append(rec.images[el.image_id].points2D[el.point2D_idx].xy)
    return CompactMap(
        scene_fingerprint=scene_fingerprint,
        xyz_P3=np.array([rec.points3D[i].xyz for i in ids], np.float64).reshape(-1, 3),
        rgb_P3=np.array([rec.points3D[i].color for i in ids], np.uint8).reshape(-1, 3),
        track_point_T=np.array(rows, np.int32),
        track_image_T=np.array(images, np.int32),
        track_point2D_T=np.array(idx, np.int32),
        track_uv_T2=np.array(uv, np.float32).reshape(-1, 2),
    )


def save(cmap: CompactMap, path: Path) -> Path:
    """Write ``cmap`` to ``path`` (compressed npz, atomically)."""
    arrays = {k: getattr(cmap, k) for k in _ARRAYS}

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, version=np.int32(FORMAT_VERSION), scene_fingerprint=cmap.scene_fingerprint,
                                **arrays)

    atomic_write(Path(path), write)
    return Path(path)


def load(path: Path) -> CompactMap:
    """Read a file written by :func:`save`, checked: array shapes, types and index ranges.

    Raises:
        PixvizError: missing, unreadable, of another format version, or inconsistent.
    """
    z = load_npz(path)
    if "version" not in z or "scene_fingerprint" not in z or any(k not in z for k in _ARRAYS):
        raise PixvizError(f"not a compact map (it needs version, scene_fingerprint, {', '.join(_ARRAYS)})", path=path)
    if int(z["version"]) != FORMAT_VERSION:
        raise PixvizError(f"compact map of format {int(z['version'])}, this pixviz reads {FORMAT_VERSION}", path=path)
    P, T = len(z["xyz_P3"]), len(z["track_point_T"])
    a = {k: check_array(z[k], path=path, name=k, kinds=kinds, shape=shape) for k, kinds, shape in (
        ("xyz_P3", "f", (P, 3)), ("rgb_P3", "u", (P, 3)), ("track_point_T", "iu", (T,)),
        ("track_image_T", "iu", (T,)), ("track_point2D_T", "iu", (T,)), ("track_uv_T2", "f", (T, 2)))}
    if T and (a["track_point_T"].min() < 0 or a["track_point_T"].max() >= P or a["track_point2D_T"].min() < 0):
        raise PixvizError("a track names a point or keypoint index out of range", path=path)
    if not (np.isfinite(a["xyz_P3"]).all() and np.isfinite(a["track_uv_T2"]).all()):
        raise PixvizError("non-finite point or keypoint positions", path=path)
    return CompactMap(scene_fingerprint=str(z["scene_fingerprint"]), **a)


@dataclass
class Fit:
    """What :func:`attach` found: the share of observations re-found and the points kept."""

    found: float
    n_points: int
    n_observations: int

    @property
    def ok(self) -> bool:
        return self.found >= MIN_FOUND


def find_keypoints(cmap: CompactMap, keypoints: dict[int, np.ndarray]) -> np.ndarray:
    """Per observation, the index of its keypoint in ``keypoints[image]`` (-1: not found; see the module doc)."""
    index_T = np.full(len(cmap.track_image_T), -1, np.int64)
    for image_id in np.unique(cmap.track_image_T):
        kps = np.asarray(keypoints.get(int(image_id), np.zeros((0, 2))), np.float64).reshape(-1, 2)
        sel = np.flatnonzero(cmap.track_image_T == image_id)
        if not len(kps):
            continue
        index_T[sel] = _find_in_image(kps, cmap.track_point2D_T[sel], cmap.track_uv_T2[sel].astype(np.float64))
    return index_T


def _find_in_image(kps_K2: np.ndarray, idx_N: np.ndarray, uv_N2: np.ndarray) -> np.ndarray:
    out = np.full(len(idx_N), -1, np.int64)
    inside = idx_N < len(kps_K2)
    at_index = np.full(len(idx_N), np.inf)
    at_index[inside] = np.linalg.norm(kps_K2[idx_N[inside]] - uv_N2[inside], axis=1)
    same = at_index <= MATCH_PX
    out[same] = idx_N[same]
    lost = np.flatnonzero(~same)
    if not len(lost):
        return out
    # the nearest free keypoints (a twin at the same pixel may be another observation's already)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(uv_N2[lost].astype(np.float32), kps_K2.astype(np.float32),
                                              k=min(_CANDIDATES, len(kps_K2)))
    taken = set(out[same].tolist())
    for row, cands in zip(lost, knn):
        free = [m.trainIdx for m in cands if m.distance <= REFIND_PX and m.trainIdx not in taken]
        if free:
            out[row] = free[0]
            taken.add(free[0])
    return out


def attach(cmap: CompactMap, rec: pycolmap.Reconstruction) -> Fit:
    """Add the points of ``cmap`` to ``rec`` (posed images whose points2D are the database's keypoints).

    Nothing is added when the fit is not :attr:`Fit.ok`.
    """
    keypoints = {i: np.array([p.xy for p in img.points2D]).reshape(-1, 2) for i, img in rec.images.items()}
    index_T = find_keypoints(cmap, keypoints)
    found_T = index_T >= 0
    found = float(np.mean(found_T)) if len(found_T) else 0.0
    if found < MIN_FOUND:
        return Fit(found, 0, 0)
    order = np.argsort(cmap.track_point_T, kind="stable")
    starts = np.searchsorted(cmap.track_point_T[order], np.arange(cmap.n_points + 1))
    n_obs = 0
    for row in range(cmap.n_points):
        obs = order[starts[row]:starts[row + 1]]
        obs = obs[found_T[obs]]
        if len(obs) < 2:
            continue
        track = pycolmap.Track()
        for o in obs:
            track.add_element(int(cmap.track_image_T[o]), int(index_T[o]))
        rec.add_point3D(cmap.xyz_P3[row], track, cmap.rgb_P3[row])
        n_obs += len(obs)
    rec.update_point_3d_errors()
    return Fit(found, rec.num_points3D(), n_obs)


def export_scene(scene_dir: Path, out: Path) -> Path:
    """Write the compact map of a mapped scene folder."""
    scene = load_scene(scene_dir)
    if not scene.num_points3D:
        raise PixvizError("the scene has no 3D points: map it first", path=scene.root)
    return save(from_reconstruction(scene.reconstruction, scene.fingerprint()), out)


if __name__ == "__main__":  # python -m pixviz.data.compact_map SCENE OUT.npz (how examples/default_map.npz is made)
    import sys

    if len(sys.argv) != 3:
        sys.exit("usage: python -m pixviz.data.compact_map SCENE OUT.npz")
    p = export_scene(Path(sys.argv[1]), Path(sys.argv[2]))
    print(f"compact map: {p} ({os.path.getsize(p) / 1e6:.2f} MB)")
