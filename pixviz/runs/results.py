"""The results folder written by ``pixviz localize``: ``poses.txt`` and ``results.jsonl`` (SPEC.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from pixviz.util.atomic_io import atomic_write_text
from pixviz.util.errors import PixvizError

POSES = "poses.txt"
RESULTS = "results.jsonl"
REQUIRED = ("name", "status")
# Fields renamed in pixviz 0.1 (issue 16): a row written before says {"select": {"select": ...}} and
# {"pnp": {"pnp": ...}}; read_results gives every row the new spelling.
RENAMED = {("select", "select"): "strategy", ("pnp", "pnp"): "backend"}


def write_results(out_dir: Path, rows: list[dict[str, Any]]) -> Path:
    """Write both files atomically (a killed run leaves the previous files or none, never half of one).

    ``poses.txt`` has a line ``name qw qx qy qz tx ty tz`` per localized query; failed queries are only in
    ``results.jsonl``, with their reason.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / RESULTS, "".join(json.dumps(r, allow_nan=False) + "\n" for r in rows))
    lines = []
    for r in rows:
        if r["status"] == "ok" and r.get("pose"):
            q, t = r["pose"]["qvec"], r["pose"]["tvec"]
            lines.append(f"{r['name']} " + " ".join(f"{v:.10g}" for v in (*q, *t)))
    atomic_write_text(out_dir / POSES, "".join(line + "\n" for line in lines))
    return out_dir


def read_results(path: Path) -> list[dict[str, Any]]:
    """Read ``results.jsonl`` (or a folder holding it).

    Raises:
        PixvizError: naming file and line for anything that is not a result object.
    """
    path = Path(path)
    if path.is_dir():
        path = path / RESULTS
    if not path.is_file():
        raise PixvizError("results not found (expected results.jsonl or a folder with it)", path=path)
    rows = []
    for lineno, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise PixvizError(f"not JSON ({e.msg})", path=path, line=lineno) from None
        if not isinstance(row, dict) or any(k not in row for k in REQUIRED):
            raise PixvizError(f"a result needs the fields {', '.join(REQUIRED)}", path=path, line=lineno)
        problem = _row_problem(row)
        if problem:
            raise PixvizError(problem, path=path, line=lineno)
        rows.append(upgrade_row(row))
    if not rows:
        raise PixvizError("no results in the file", path=path)
    return rows


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _count(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


# field -> (what it must be, the check); fields a row lacks are not checked (older files, other writers)
_FIELDS: dict[str, tuple[str, Any]] = {
    "name": ("a non-empty string", lambda v: isinstance(v, str) and bool(v)),
    "status": ("a string", lambda v: isinstance(v, str)),
    "t_err": ("a number >= 0 or null", lambda v: v is None or (_number(v) and v >= 0)),
    "r_err_deg": ("a number >= 0 or null", lambda v: v is None or (_number(v) and v >= 0)),
    "n_keypoints": ("a count", _count),
    "n_inliers": ("a count", _count),
    "inlier_ratio": ("a number in [0, 1]", lambda v: _number(v) and 0 <= v <= 1),
    "scene_extent": ("a number > 0 or null", lambda v: v is None or (_number(v) and v > 0)),
    "timings": ("an object of numbers", lambda v: isinstance(v, dict) and all(map(_number, v.values()))),
    "pose": ("null or {qvec: 4 numbers, tvec: 3 numbers}", lambda v: v is None or (
        isinstance(v, dict) and all(isinstance(v.get(k), list) and len(v[k]) == n and all(map(_number, v[k]))
                                    for k, n in (("qvec", 4), ("tvec", 3))))),
}


def _row_problem(row: dict[str, Any]) -> str | None:
    for key, (what, ok) in _FIELDS.items():
        if key in row and not ok(row[key]):
            return f"{key} must be {what}, not {json.dumps(row[key])[:60]}"
    if row["status"] == "ok" and row.get("t_err", 0.0) is None:
        return "an ok result needs its t_err"
    return None


def upgrade_row(row: dict[str, Any]) -> dict[str, Any]:
    """``row`` with the settings fields of older files renamed (:data:`RENAMED`); other rows as they are."""
    for (group, old), new in RENAMED.items():
        settings = row.get(group)
        if isinstance(settings, dict) and old in settings and new not in settings:
            row[group] = {(new if k == old else k): v for k, v in settings.items()}
    return row
