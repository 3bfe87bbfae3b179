"""'Export' from the viewer: the current query, its panels, figures and the split's results, written into a
folder under the export root. A name typed in the GUI can never leave that root."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from pixviz.data.images import write_image
from pixviz.runs.results import write_results
from pixviz.util.atomic_io import atomic_write_text
from pixviz.util.errors import PixvizError

_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


def safe_export_dir(root: str | Path, name: str) -> Path:
    """``root/name`` for a plain folder name (letters, digits, ``._-``; no separators, no ``..``).

    Raises:
        PixvizError: for any other name, or when the result would resolve outside ``root`` (a symlink).
    """
    name = (name or "").strip()
    if not _SAFE.match(name) or name in (".", "..") or ".." in name:
        raise PixvizError(f"export name {name!r} is not a plain folder name (letters, digits, '.', '_', '-')")
    root = Path(root).resolve()
    out = (root / name).resolve()
    if out.parent != root:
        raise PixvizError(f"export name {name!r} leaves the export folder", path=root)
    return out


def _settings_json(settings) -> dict[str, Any]:
    return {"select": dataclasses.asdict(settings.select), "pnp": dataclasses.asdict(settings.pnp),
            "label": settings.label}


def write_export(out: Path, *, scene, query: str, settings: dict, results: dict, panels: dict, figures: dict,
                 split: dict) -> list[Path]:
    """Write everything; returns the files written.

    Args:
        settings: label -> :class:`~pixviz.viewer.compute.Settings`.
        results: label -> the query's QueryResult.
        panels: name -> RGB image (the 2D panels as shown).
        figures: name -> plotly figure.
        split: label -> {query: QueryResult} of the test split.
    """
    from pixviz.runs.localize_split import (
        result_rows,  # lazy: pixviz.runs.localize_split costs 2.0 s at import (measured)
    )
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    meta = {"scene": str(scene.root), "query": query, "settings": {k: _settings_json(s) for k, s in settings.items()},
            "results": {k: r.to_json() for k, r in results.items() if r is not None}}
    atomic_write_text(out / "query.json", json.dumps(meta, indent=1, default=_jsonable) + "\n")
    written.append(out / "query.json")
    for name, img in panels.items():
        if img is not None:
            write_image(out / f"{name}.png", img)
            written.append(out / f"{name}.png")
    for name, fig in figures.items():
        atomic_write_text(out / f"figure_{name}.json", fig.to_json())
        written.append(out / f"figure_{name}.json")
    for label, res in split.items():
        if res:
            d = write_results(out / f"split_{label}", result_rows(list(res.values()), scene))
            written += [d / "results.jsonl", d / "poses.txt"]
    return written


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
