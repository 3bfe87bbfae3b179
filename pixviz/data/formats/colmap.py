"""COLMAP models: find them in a scene folder, read them with pycolmap, write them atomically.

pycolmap does the reading; when it rejects a text model, :func:`check_text_model` finds the offending line so
the error can name it (pycolmap's own message names only its C++ source line).
"""

from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path

import pycolmap

from pixviz.data.formats.colmap_bin import check_binary_model
from pixviz.util.atomic_io import replace_dir
from pixviz.util.errors import PixvizError

MODEL_FILES = ("cameras", "images", "points3D")
# Parameter counts of the COLMAP camera models we may meet in text files.
_MODEL_PARAMS = {
    "SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8, "OPENCV_FISHEYE": 8,
    "FULL_OPENCV": 12, "FOV": 5, "SIMPLE_RADIAL_FISHEYE": 4, "RADIAL_FISHEYE": 5, "THIN_PRISM_FISHEYE": 12,
    "RAD_TAN_THIN_PRISM_FISHEYE": 16,
}


def model_format(folder: Path) -> str | None:
    """``"bin"`` or ``"txt"`` when ``folder`` holds a whole COLMAP model, else None."""
    for ext in ("bin", "txt"):
        if all((folder / f"{name}.{ext}").is_file() for name in MODEL_FILES):
            return ext
    return None


def find_model_dir(root: Path) -> Path | None:
    """The model folder of a scene: ``sparse/0/``, ``sparse/`` or the folder itself, first found wins."""
    for cand in (root / "sparse" / "0", root / "sparse", root):
        if model_format(cand):
            return cand
    return None


def read_model(model_dir: Path) -> pycolmap.Reconstruction:
    """Read a COLMAP model (bin or txt).

    Raises:
        PixvizError: naming the file (and, for text models, the line) pycolmap rejected.
    """
    fmt = model_format(model_dir)
    if fmt is None:
        raise PixvizError("no COLMAP model (cameras, images, points3D as .bin or .txt)", path=model_dir)
    if fmt == "txt":
        check_text_model(model_dir)
    else:
        check_binary_model(model_dir, list(_MODEL_PARAMS.values()))  # (COLMAP's model ids are this order)
    try:
        return pycolmap.Reconstruction(model_dir)
    except Exception as e:  # pycolmap raises ValueError/RuntimeError with C++ check text
        msg = str(e).splitlines()[0][:200] if str(e) else type(e).__name__
        raise PixvizError(f"pycolmap could not read the model: {msg}", path=model_dir) from None


def write_model(rec: pycolmap.Reconstruction, model_dir: Path, *, text: bool = True) -> Path:
    """Write ``rec`` to ``model_dir`` all at once: a temp folder beside it, renamed when complete."""
    model_dir = Path(model_dir)
    model_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{model_dir.name}.", dir=model_dir.parent))
    try:
        if text:
            rec.write_text(tmp)
        else:
            rec.write_binary(tmp)
        replace_dir(tmp, model_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return model_dir


def _data_lines(path: Path, *, comments: bool = False):
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise PixvizError(f"not a text file ({e.reason})", path=path) from None
    for lineno, line in enumerate(text.splitlines(), start=1):
        if line.startswith("#") and not comments:
            continue
        yield lineno, line.split()


def _numbers(path: Path, lineno: int, fields: list[str], kinds: str) -> None:
    """Check ``fields`` against ``kinds`` ('i' integer, 'f' float, 's' anything)."""
    for value, kind in zip(fields, kinds):
        try:
            if kind == "i":
                int(value)
            elif kind == "f":
                float(value)
        except ValueError:
            raise PixvizError(f"{value!r} is not a number", path=path, line=lineno) from None


def check_text_model(model_dir: Path) -> None:
    """Validate the three text files line by line; raise :class:`PixvizError` at the first bad line.

    Checks what pycolmap would reject without naming a line: field counts, numbers, camera models and their
    parameter counts, duplicate ids and names, and references between the files.
    """
    cams = model_dir / "cameras.txt"
    camera_ids: set[int] = set()
    for lineno, f in _data_lines(cams):
        if not f:
            continue
        if len(f) < 4:
            raise PixvizError("camera line needs 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]'", path=cams, line=lineno)
        _numbers(cams, lineno, f, "isii" + "f" * (len(f) - 4))
        if f[1] not in _MODEL_PARAMS:
            raise PixvizError(f"unknown camera model {f[1]!r}", path=cams, line=lineno)
        if len(f) - 4 != _MODEL_PARAMS[f[1]]:
            raise PixvizError(f"{f[1]} needs {_MODEL_PARAMS[f[1]]} parameters, got {len(f) - 4}", path=cams, line=lineno)
        if int(f[2]) <= 0 or int(f[3]) <= 0:
            raise PixvizError("image size must be positive", path=cams, line=lineno)
        if not all(math.isfinite(float(v)) for v in f[4:]):
            raise PixvizError("non-finite camera parameter", path=cams, line=lineno)
        if int(f[0]) in camera_ids:
            raise PixvizError(f"camera {f[0]} is defined twice", path=cams, line=lineno)
        camera_ids.add(int(f[0]))
    imgs = model_dir / "images.txt"
    point2D_refs: dict[int, list[int]] = {}  # image id -> point3D id of each 2D point (-1: none)
    ref_lines: dict[int, int] = {}
    names: set[str] = set()
    current: int | None = None
    # COLMAP takes the line after an image line as its 2D points, whatever it holds; comments only between images.
    for lineno, f in _data_lines(imgs, comments=True):
        if current is not None:
            if len(f) % 3:
                raise PixvizError("2D point line needs triples 'X Y POINT3D_ID'", path=imgs, line=lineno)
            _numbers(imgs, lineno, f, "ffi" * (len(f) // 3))
            point2D_refs[current] = [int(v) for v in f[2::3]]
            ref_lines[current] = lineno
            current = None
            continue
        if not f or f[0].startswith("#"):
            continue
        if len(f) < 10:
            raise PixvizError("image line needs 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'", path=imgs, line=lineno)
        _numbers(imgs, lineno, f, "ifffffffi")
        values = [float(v) for v in f[1:8]]
        if not all(math.isfinite(v) for v in values) or sum(v * v for v in values[:4]) < 1e-12:
            raise PixvizError("non-finite pose or zero quaternion", path=imgs, line=lineno)
        if int(f[8]) not in camera_ids:
            raise PixvizError(f"camera {f[8]} is not in {cams.name}", path=imgs, line=lineno)
        image_id, name = int(f[0]), " ".join(f[9:])
        if image_id < 0 or int(f[8]) < 0:
            raise PixvizError("ids must not be negative", path=imgs, line=lineno)
        if image_id in point2D_refs or name in names:
            raise PixvizError(f"image {image_id} ({name}) is defined twice", path=imgs, line=lineno)
        names.add(name)
        point2D_refs[image_id] = []
        current = image_id
    pts = model_dir / "points3D.txt"
    point_ids: set[int] = set()
    for lineno, f in _data_lines(pts):
        if not f:
            continue
        if len(f) < 8 or (len(f) - 8) % 2:
            raise PixvizError("point line needs 'POINT3D_ID X Y Z R G B ERROR TRACK[]'", path=pts, line=lineno)
        _numbers(pts, lineno, f, "ifffiiif" + "ii" * ((len(f) - 8) // 2))
        pid = int(f[0])
        if pid < 0:
            raise PixvizError("point ids must not be negative", path=pts, line=lineno)
        if pid in point_ids:
            raise PixvizError(f"point {f[0]} is defined twice", path=pts, line=lineno)
        point_ids.add(pid)
        if not all(0 <= int(c) <= 255 for c in f[4:7]) or not all(math.isfinite(float(v)) for v in f[1:4]):
            raise PixvizError("colour outside 0..255 or non-finite position", path=pts, line=lineno)
        for k in range(8, len(f), 2):
            img, idx = int(f[k]), int(f[k + 1])
            if img not in point2D_refs or not 0 <= idx < len(point2D_refs[img]):
                raise PixvizError(f"track element ({img}, {idx}) names no 2D point of {imgs.name}", path=pts, line=lineno)
            if point2D_refs[img][idx] != pid:
                raise PixvizError(f"track element ({img}, {idx}) disagrees with {imgs.name} line {ref_lines[img]}, "
                                  f"which gives that 2D point to point {point2D_refs[img][idx]}", path=pts, line=lineno)
    for img, refs in point2D_refs.items():
        missing = [r for r in refs if r != -1 and r not in point_ids]
        if missing:
            raise PixvizError(f"2D point refers to 3D point {missing[0]}, which {pts.name} does not have",
                              path=imgs, line=ref_lines[img])
