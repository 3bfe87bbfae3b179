"""Checks of a binary COLMAP model before pycolmap reads it: sizes, counts and references.

pycolmap trusts the counts in a ``.bin`` file: a corrupt one made it allocate for 2**40 records and hang, or read
past the end. :func:`check_binary_model` walks the files (COLMAP's layout, little-endian) and raises a one-line
:class:`PixvizError` naming the file and the byte where it stops making sense.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np

from pixviz.util.errors import PixvizError

_POINT2D = np.dtype([("xy", "<f8", 2), ("point3D_id", "<i8")])
_TRACK_ELEMENT = np.dtype([("image_id", "<u4"), ("point2D_idx", "<u4")])


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path, self.data, self.pos = path, path.read_bytes(), 0

    def fail(self, what: str) -> PixvizError:
        return PixvizError(f"{what} (at byte {self.pos} of {len(self.data)})", path=self.path)

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise self.fail("truncated")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def unpack(self, fmt: str) -> tuple:
        return struct.unpack("<" + fmt, self.take(struct.calcsize("<" + fmt)))

    def count(self, what: str, min_bytes: int, wide: bool = True) -> int:
        """A record count, refused when that many records of ``min_bytes`` cannot fit in what is left."""
        (n,) = self.unpack("Q" if wide else "I")
        if n * min_bytes > len(self.data) - self.pos:
            raise self.fail(f"{n} {what} cannot fit in the file")
        return n

    def array(self, dtype: np.dtype, n: int) -> np.ndarray:
        return np.frombuffer(self.take(n * dtype.itemsize), dtype)

    def name(self) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise self.fail("an image name is not terminated")
        raw = self.take(end - self.pos + 1)[:-1]
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise self.fail("an image name is not UTF-8") from None

    def end(self) -> None:
        if self.pos != len(self.data):
            raise self.fail("trailing bytes after the last record")


def _cameras(path: Path, num_params: list[int]) -> set[int]:
    r, ids = _Reader(path), set()
    for _ in range(r.count("cameras", 24)):
        cam_id, model, width, height = r.unpack("IiQQ")
        if not 0 <= model < len(num_params):
            raise r.fail(f"camera {cam_id} has the unknown model id {model}")
        params = r.unpack(f"{num_params[model]}d")
        if not (0 < width < 2**20 and 0 < height < 2**20) or not np.isfinite(params).all():
            raise r.fail(f"camera {cam_id} has a size of {width} x {height} or a non-finite parameter")
        ids.add(cam_id)
    r.end()
    return ids


def _images(path: Path, camera_ids: set[int]) -> dict[int, np.ndarray]:
    r, points2D = _Reader(path), {}
    for _ in range(r.count("images", 73)):
        image_id, *pose, camera_id = r.unpack("I7dI")
        if camera_id not in camera_ids:
            raise r.fail(f"image {image_id} names camera {camera_id}, which cameras.bin does not have")
        if not np.isfinite(pose).all():
            raise r.fail(f"image {image_id} has a non-finite pose")
        r.name()
        points2D[image_id] = r.array(_POINT2D, r.count("points2D", _POINT2D.itemsize))["point3D_id"]
    r.end()
    return points2D


def _points3D(path: Path, points2D: dict[int, np.ndarray]) -> np.ndarray:
    r, ids, tracks = _Reader(path), [], []
    for _ in range(r.count("points", 51)):
        point_id, x, y, z = r.unpack("Q3d")
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            raise r.fail(f"point {point_id} is not finite")
        r.take(3 + 8)  # rgb, error
        tracks.append(r.take(_TRACK_ELEMENT.itemsize * r.count("track elements", _TRACK_ELEMENT.itemsize)))
        ids.append(point_id)
    r.end()
    track = np.frombuffer(b"".join(tracks), _TRACK_ELEMENT)
    known = np.array(sorted(points2D), np.int64)
    sizes = np.array([len(points2D[i]) for i in known], np.int64)
    at = np.searchsorted(known, track["image_id"]).clip(0, max(len(known) - 1, 0))
    bad = ((known[at] != track["image_id"]) | (track["point2D_idx"] >= sizes[at])) if len(known) else \
        np.ones(len(track), bool)
    if bad.any():
        k = int(np.argmax(bad))
        raise PixvizError(f"a track names keypoint {track['point2D_idx'][k]} of image {track['image_id'][k]}, which "
                          "images.bin does not have", path=path)
    return np.array(ids, np.int64)


def _frames_and_rigs(model_dir: Path) -> None:
    """Counts that fit (COLMAP >= 3.12 writes these beside the model; their records are small)."""
    if (model_dir / "rigs.bin").is_file():
        r = _Reader(model_dir / "rigs.bin")
        for _ in range(r.count("rigs", 16)):
            _rig_id, n_sensors = r.unpack("II")
            if n_sensors > len(r.data):
                raise r.fail(f"{n_sensors} sensors cannot fit in the file")
            if n_sensors:
                r.unpack("iI")  # the reference sensor
            for _ in range(n_sensors - 1):
                _type, _id, has_pose = r.unpack("iIB")
                if has_pose:
                    r.unpack("7d")
        r.end()
    if (model_dir / "frames.bin").is_file():
        r = _Reader(model_dir / "frames.bin")
        for _ in range(r.count("frames", 68)):
            r.unpack("II7d")
            r.take(16 * r.count("data ids", 16, wide=False))
        r.end()


def check_binary_model(model_dir: Path, num_params: list[int]) -> None:
    """Walk ``cameras.bin``, ``images.bin``, ``points3D.bin`` (and ``rigs.bin``, ``frames.bin`` when present).

    ``num_params``: the parameter count of each camera model id. Raises :class:`PixvizError` at the first problem.
    """
    camera_ids = _cameras(model_dir / "cameras.bin", num_params)
    points2D = _images(model_dir / "images.bin", camera_ids)
    point_ids = _points3D(model_dir / "points3D.bin", points2D)
    observed = np.concatenate([ids[ids >= 0] for ids in points2D.values()] or [np.zeros(0, np.int64)])
    missing = observed[~np.isin(observed, point_ids)]
    if len(missing):
        raise PixvizError(f"a keypoint observes point {int(missing[0])}, which points3D.bin does not have",
                          path=model_dir / "images.bin")
    _frames_and_rigs(model_dir)
