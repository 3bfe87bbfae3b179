"""Image reading with one clear error per bad file."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

from pixviz.util.atomic_io import atomic_write_bytes
from pixviz.util.errors import PixvizError

MAX_PIXELS = 100_000_000  # refuse decompression bombs before decoding


class ImageReadError(PixvizError):
    """One image could not be read: a per-image failure (the rest of a folder goes on), not a whole-run error."""


def _check_size(path: Path) -> None:
    """Refuse huge images from their header, before decoding allocates them."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # our own limit below decides
            with Image.open(path) as im:
                w, h = im.size
    except (UnidentifiedImageError, OSError, ValueError):
        return  # not something PIL knows: OpenCV's decoder decides
    except Image.DecompressionBombError:
        raise ImageReadError("image too large (decompression bomb)", path=path) from None
    if w * h > MAX_PIXELS:
        raise ImageReadError(f"image too large ({w}x{h})", path=path)


def _read(path: Path, flags: int) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise ImageReadError("image file not found", path=path)
    if path.stat().st_size == 0:
        raise ImageReadError("image file is empty", path=path)
    _check_size(path)
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, flags)
    if img is None:
        raise ImageReadError("not a readable image (truncated or unknown format)", path=path)
    if img.shape[0] * img.shape[1] > MAX_PIXELS:
        raise ImageReadError(f"image too large ({img.shape[1]}x{img.shape[0]})", path=path)
    return img


def read_rgb(path: Path) -> np.ndarray:
    """HxWx3 uint8 RGB (grayscale is expanded, 16-bit is scaled down, alpha dropped)."""
    img = _read(path, cv2.IMREAD_UNCHANGED)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ImageReadError(f"unsupported pixel type {img.dtype}", path=path)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img)


def read_gray(path: Path) -> np.ndarray:
    """HxW array as stored (label maps: uint8, unchanged)."""
    img = _read(path, cv2.IMREAD_UNCHANGED)
    if img.ndim != 2:
        raise PixvizError("expected a single-channel image", path=path)
    return img


def write_image(path: Path, img: np.ndarray, *, quality: int = 95) -> None:
    """Write RGB (HxWx3) or single-channel images; PNG or JPEG by extension; atomically."""
    path = Path(path)
    arr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    ext = path.suffix.lower()
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if ext in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(ext, arr, params)
    if not ok:
        raise PixvizError("could not encode image", path=path)
    atomic_write_bytes(path, buf.tobytes())
