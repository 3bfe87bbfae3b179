"""Shared test helpers: paths to ../shared/data and running the CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
TEMPLE = DATA / "templeRing_colmap"
KERMIT = DATA / "bundler_kermit"
SACRE = DATA / "sacre_coeur_imc21"
FORMATS = DATA / "formats"


def run_cli(*args: str, check: bool = False, env: dict | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run ``python -m pixviz ARGS`` in a subprocess and capture its output."""
    import os

    full_env = {**os.environ, "PIXVIZ_PROGRESS": "0", **(env or {})}
    proc = subprocess.run([sys.executable, "-m", "pixviz", *map(str, args)], capture_output=True, text=True,
                          env=full_env, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"pixviz {' '.join(map(str, args))} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


def temple_subset(dst: Path, n_train: int, n_test: int = 2) -> Path:
    """A scene folder with the templeRing model, its images linked, and a train/test split of the first images."""
    dst.mkdir(parents=True, exist_ok=True)
    for f in ("cameras.txt", "images.txt", "points3D.txt"):
        (dst / f).write_bytes((TEMPLE / f).read_bytes())
    (dst / "images").symlink_to(TEMPLE / "images", target_is_directory=True)
    train = (TEMPLE / "train.txt").read_text().split()[:n_train]
    test = (TEMPLE / "test.txt").read_text().split()[:n_test]
    (dst / "train.txt").write_text("\n".join(train) + "\n")
    (dst / "test.txt").write_text("\n".join(test) + "\n")
    return dst


def listening_addresses(port: int) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp{,6} write them) of sockets listening on ``port``."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            addr, p = parts[1].rsplit(":", 1)
            if int(p, 16) == port and parts[3] == "0A":  # LISTEN
                found.add(addr)
    return found
