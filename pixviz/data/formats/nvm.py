"""VisualSFM NVM_V3 models (``reconstruction.nvm`` of Cambridge Landmarks).

Per camera ``file focal qw qx qy qz Cx Cy Cz radial 0`` (world-to-camera rotation, camera centre); per point
``X Y Z R G B n`` then n times ``img feat x y`` with x, y measured from the image centre.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pixviz.data.geometry import Pose, quat_to_rotmat
from pixviz.util.atomic_io import atomic_write_text
from pixviz.util.errors import PixvizError


@dataclass
class NvmCamera:
    name: str
    focal: float
    pose: Pose
    radial: float


@dataclass
class NvmPoint:
    xyz: np.ndarray
    rgb: np.ndarray
    # (camera index, feature index, x, y) per observation; x, y relative to the image centre.
    observations: list[tuple[int, int, float, float]] = field(default_factory=list)


@dataclass
class NvmModel:
    cameras: list[NvmCamera]
    points: list[NvmPoint]


class _Lines:
    """Numbered non-empty lines, so every error can name its line."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise PixvizError(f"not a text file ({e.reason})", path=path) from None
        self.items = [(i, ln) for i, ln in enumerate(text.splitlines(), start=1) if ln.strip()]
        self.pos = 0

    def next(self, what: str) -> tuple[int, list[str]]:
        if self.pos >= len(self.items):
            last = self.items[-1][0] if self.items else 1
            raise PixvizError(f"file ends before {what}", path=self.path, line=last)
        lineno, line = self.items[self.pos]
        self.pos += 1
        return lineno, line.split()

    def error(self, lineno: int, message: str) -> PixvizError:
        return PixvizError(message, path=self.path, line=lineno)


def _floats(lines: _Lines, lineno: int, fields: list[str]) -> np.ndarray:
    try:
        values = np.array([float(v) for v in fields], dtype=np.float64)
    except ValueError:
        raise lines.error(lineno, "non-numeric value") from None
    if not np.isfinite(values).all():
        raise lines.error(lineno, "non-finite value")
    return values


def _count(lines: _Lines, what: str) -> int:
    lineno, fields = lines.next(f"the number of {what}")
    if len(fields) != 1 or not fields[0].isdigit():
        raise lines.error(lineno, f"expected the number of {what}, got {' '.join(fields)[:60]!r}")
    return int(fields[0])


def read_nvm(path: Path) -> NvmModel:
    """Read the first model of an NVM_V3 file.

    Raises:
        PixvizError: naming file and line for anything malformed.
    """
    if not path.is_file():
        raise PixvizError("NVM file not found", path=path)
    lines = _Lines(path)
    lineno, header = lines.next("the NVM_V3 header")
    if not header or header[0] != "NVM_V3":
        raise lines.error(lineno, "not an NVM_V3 file (first line must be NVM_V3)")
    cameras: list[NvmCamera] = []
    for _ in range(_count(lines, "cameras")):
        lineno, f = lines.next("a camera line")
        if len(f) != 11:
            raise lines.error(lineno, f"camera line needs 11 fields (name focal qw qx qy qz Cx Cy Cz radial 0), got {len(f)}")
        v = _floats(lines, lineno, f[1:10])
        if v[0] <= 0:
            raise lines.error(lineno, f"focal length {v[0]} is not positive")
        try:
            R = quat_to_rotmat(v[1:5])
        except ValueError:
            raise lines.error(lineno, "zero quaternion") from None
        cameras.append(NvmCamera(f[0], float(v[0]), Pose.from_center(R, v[5:8]), float(v[8])))
    points: list[NvmPoint] = []
    if lines.pos < len(lines.items):
        for _ in range(_count(lines, "points")):
            lineno, f = lines.next("a point line")
            if len(f) < 7:
                raise lines.error(lineno, f"point line needs 'X Y Z R G B n ...', got {len(f)} fields")
            v = _floats(lines, lineno, f[:6])
            if not f[6].isdigit():
                raise lines.error(lineno, f"observation count {f[6]!r} is not an integer")
            n = int(f[6])
            if len(f) != 7 + 4 * n:
                raise lines.error(lineno, f"point with {n} observations needs {7 + 4 * n} fields, got {len(f)}")
            obs = []
            for k in range(n):
                img, feat, x, y = f[7 + 4 * k : 11 + 4 * k]
                if not (img.isdigit() and feat.lstrip("-").isdigit()):
                    raise lines.error(lineno, "observation indices must be integers")
                if int(img) >= len(cameras):
                    raise lines.error(lineno, f"observation of camera {img}, but the model has {len(cameras)}")
                xy = _floats(lines, lineno, [x, y])
                obs.append((int(img), int(feat), float(xy[0]), float(xy[1])))
            if not (0 <= v[3:6]).all() or not (v[3:6] <= 255).all():
                raise lines.error(lineno, "colour outside 0..255")
            points.append(NvmPoint(v[:3], v[3:6].astype(np.uint8), obs))
    return NvmModel(cameras, points)


def write_nvm(path: Path, model: NvmModel) -> None:
    """Write an NVM_V3 file (tests build Cambridge-format scenes with it)."""
    rows = ["NVM_V3", "", str(len(model.cameras))]
    for c in model.cameras:
        q, C = c.pose.qvec, c.pose.center
        rows.append(f"{c.name} {c.focal:.9f} " + " ".join(f"{x:.12f}" for x in (*q, *C, c.radial)) + " 0")
    rows += ["", str(len(model.points))]
    for p in model.points:
        obs = " ".join(f"{i} {fi} {x:.6f} {y:.6f}" for i, fi, x, y in p.observations)
        rows.append(" ".join(f"{x:.9f}" for x in p.xyz) + " " + " ".join(str(int(c)) for c in p.rgb) + f" {len(p.observations)} {obs}")
    atomic_write_text(path, "\n".join(rows) + "\n")
