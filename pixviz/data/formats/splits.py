"""Split files: ``train.txt`` / ``test.txt``, one image name a line."""

from __future__ import annotations

import re
from pathlib import Path, PurePosixPath

from pixviz.util.atomic_io import atomic_write_text
from pixviz.util.errors import PixvizError


def read_split(path: Path, known_names: set[str] | None = None) -> list[str]:
    """Read image names, one per line (blank lines and ``#`` comments skipped).

    Raises:
        PixvizError: naming file and line, for a name that is not in ``known_names``.
    """
    names: list[str] = []
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise PixvizError(f"not a text file ({e.reason})", path=path) from None
    for lineno, raw in enumerate(text.splitlines(), start=1):
        name = raw.strip()
        if not name or name.startswith("#"):
            continue
        if known_names is not None and name not in known_names:
            raise PixvizError(f"image {name!r} is not in the scene's model", path=path, line=lineno)
        names.append(name)
    return names


def check_image_name(name: str, *, path: Path, line: int | None = None) -> None:
    """An image name is a path relative to the scene's image folder that stays inside it (not absolute, no ``..``).

    Raises:
        PixvizError: naming ``path`` (and ``line``) where the name was read.
    """
    parts = PurePosixPath(name.replace("\\", "/")).parts
    if not name.strip() or name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name) or ".." in parts:
        raise PixvizError(f"image name {name!r} is not a path inside the scene's image folder (absolute or with ..)",
                          path=path, line=line)


def write_split(path: Path, names: list[str]) -> None:
    atomic_write_text(path, "".join(f"{n}\n" for n in names))
