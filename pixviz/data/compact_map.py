"""A mapped scene's 3D points in a few MB: positions, colours and tracks, without keypoints or descriptors.

``pixviz demo`` ships one for the default synthetic scene (``examples/default_map.npz``): a fresh machine then
renders the images and runs SIFT (the ``sift`` strategy needs the descriptors) but skips the matching and the
triangulation (83 + 11 s of the 5.5 min generation on this project's 2 cores, measured idle).

The file (``.npz``) holds the train images' ``scene_fingerprint`` (:meth:`Scene.fingerprint`: names, poses,
cameras) and, per point, ``xyz_P3`` and ``rgb_P3``; per observation, the point's row (``track_point_T``), the image id
(``track_image_T``), the keypoint's index in that image (``track_point2D_T``) and its position (``track_uv_T2``,
COLMAP's pixel convention). Loading checks each observation against the keypoint SIFT finds now at that index: it
must lie within :data:`MATCH_PX` of the stored position (a CPU whose arithmetic moves keypoints by a hair still
gets the map; the index is needed as well because SIFT puts keypoints of several orientations at one position).
Points left with fewer than two observations are dropped; when fewer than :data:`MIN_FOUND` of the observations
are found, the file does not fit these images and the caller maps from scratch.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from pixviz.util.atomic_io import atomic_write
from pixviz.util.errors import PixvizError

FORMAT_VERSION = 1
MATCH_PX = 0.05
MIN_FOUND = 0.99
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
    """Read a file written by :func:`save`.

    Raises:
        PixvizError: missing, unreadable or of another format version.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            if int(z["version"]) != FORMAT_VERSION:
                raise PixvizError(f"compact map of format {int(z['version'])}, this pixviz reads {FORMAT_VERSION}",
                                  path=path)
            return CompactMap(scene_fingerprint=str(z["scene_fingerprint"]), **{k: z[k] for k in _ARRAYS})
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise PixvizError(f"unreadable compact map ({e})", path=path) from None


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
    """Per observation, whether ``keypoints[image][index]`` exists and lies within :data:`MATCH_PX` of the stored
    position."""
    found_T = np.zeros(len(cmap.track_image_T), bool)
    for image_id in np.unique(cmap.track_image_T):
        kps = keypoints.get(int(image_id), np.zeros((0, 2)))
        sel = np.flatnonzero(cmap.track_image_T == image_id)
        idx = cmap.track_point2D_T[sel]
        inside = idx < len(kps)
        dist = np.full(len(sel), np.inf)
        dist[inside] = np.linalg.norm(kps[idx[inside]] - cmap.track_uv_T2[sel[inside]], axis=1)
        found_T[sel] = dist <= MATCH_PX
    return found_T


def attach(cmap: CompactMap, rec: pycolmap.Reconstruction) -> Fit:
    """Add the points of ``cmap`` to ``rec`` (posed images whose points2D are the database's keypoints).

    Nothing is added when the fit is not :attr:`Fit.ok`.
    """
    keypoints = {i: np.array([p.xy for p in img.points2D]).reshape(-1, 2) for i, img in rec.images.items()}
    found_T = find_keypoints(cmap, keypoints)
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
            track.add_element(int(cmap.track_image_T[o]), int(cmap.track_point2D_T[o]))
        rec.add_point3D(cmap.xyz_P3[row], track, cmap.rgb_P3[row])
        n_obs += len(obs)
    rec.update_point_3d_errors()
    return Fit(found, rec.num_points3D(), n_obs)


def export_scene(scene_dir: Path, out: Path) -> Path:
    """Write the compact map of a mapped scene folder."""
    from pixviz.data.scene import load_scene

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
