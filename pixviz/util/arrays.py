"""Arrays read from files the user hands over (``.npz``, ``.npy``): bounded in size, checked in shape and type."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from pixviz.util.errors import PixvizError

MAX_NPZ_BYTES = 2 << 30  # what the members of an .npz may decompress to, all together


def load_npz(path: Path, *, max_bytes: int = MAX_NPZ_BYTES) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` (no pickles), refused before decompressing when its members would exceed
    ``max_bytes`` (a zip bomb: a few KB on disk, gigabytes in memory).

    Raises:
        PixvizError: naming the file.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            total = sum(info.file_size for info in zf.infolist())
        if total > max_bytes:
            raise PixvizError(f"the arrays would take {total / 1e6:,.0f} MB once decompressed (at most "
                              f"{max_bytes / 1e6:,.0f} MB)", path=path)
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise PixvizError(f"unreadable arrays file ({str(e).splitlines()[0][:160] if str(e) else type(e).__name__})",
                          path=path) from None


def check_array(a: np.ndarray, *, path: Path, name: str, kinds: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """``a`` when its dtype kind is one of ``kinds`` (numpy's codes: "f" float, "i"/"u" integer) and its shape
    matches ``shape`` (None: any size on that axis); else a one-line error naming the file and the array."""
    ok = a.dtype.kind in kinds and a.ndim == len(shape) and all(s is None or s == n for s, n in zip(shape, a.shape))
    if not ok:
        want = " x ".join("N" if s is None else str(s) for s in shape)
        raise PixvizError(f"{name} is {a.dtype} of shape {a.shape}, expected {kinds!r} of shape {want}", path=path)
    return a
