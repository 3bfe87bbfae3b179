"""Cambridge Landmarks pose lists (``dataset_train.txt`` / ``dataset_test.txt``).

Three header lines, then ``seqN/frameXXXXX.png X Y Z W P Q R``: XYZ is the camera centre in world coordinates,
WPQR the world-to-camera rotation quaternion (w first, sign not canonical). Some copies carry an absolute
Windows prefix before ``seqN/...``: it is dropped.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from pixviz.data.formats import splits
from pixviz.data.geometry import Pose, quat_to_rotmat
from pixviz.util.atomic_io import atomic_write_text
from pixviz.util.errors import PixvizError

HEADER_LINES = 3
_ABSOLUTE = re.compile(r"^([A-Za-z]:)?/")


def normalize_name(raw: str) -> str:
    """``D:/x/ShopFacade/seq2/frame00008.png`` -> ``seq2/frame00008.png``; relative names stay as they are."""
    name = raw.replace("\\", "/")
    if _ABSOLUTE.match(name):
        name = "/".join(name.split("/")[-2:])
    return name


def read_pose_list(path: Path) -> list[tuple[str, Pose]]:
    """Read a Cambridge pose list.

    Returns:
        ``(name, world-to-camera pose)`` per data line, in file order.

    Raises:
        PixvizError: naming file and line for a malformed line.
    """
    if not path.is_file():
        raise PixvizError("pose list not found", path=path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as e:
        raise PixvizError(f"not a text file ({e.reason})", path=path) from None
    out: list[tuple[str, Pose]] = []
    for lineno, line in enumerate(lines[HEADER_LINES:], start=HEADER_LINES + 1):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) != 8:
            raise PixvizError(f"expected 'name X Y Z W P Q R' (8 fields), got {len(fields)}", path=path, line=lineno)
        try:
            values = np.array([float(v) for v in fields[1:]])
        except ValueError:
            raise PixvizError("non-numeric pose value", path=path, line=lineno) from None
        if not np.isfinite(values).all():
            raise PixvizError("non-finite pose value", path=path, line=lineno)
        center, q = values[:3], values[3:]
        if not math.isclose(float(np.linalg.norm(q)), 1.0, abs_tol=1e-2):
            raise PixvizError(f"quaternion norm {np.linalg.norm(q):.4f} is not 1", path=path, line=lineno)
        name = normalize_name(fields[0])
        splits.check_image_name(name, path=path, line=lineno)
        out.append((name, Pose.from_center(quat_to_rotmat(q), center)))
    return out


def write_pose_list(path: Path, entries: list[tuple[str, Pose]]) -> None:
    """Write a pose list in the Cambridge layout (used by tests and exports)."""
    rows = ["Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]", ""]
    for name, pose in entries:
        c, q = pose.center, pose.qvec
        rows.append(f"{name} " + " ".join(f"{v:.6f}" for v in (*c, *q)))
    atomic_write_text(path, "\n".join(rows) + "\n")
