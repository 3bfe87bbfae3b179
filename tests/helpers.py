"""Shared test helpers: paths to ../shared/data, running the CLI, the browser tests' chromium, and network
outputs made from GT depth."""

from __future__ import annotations

import os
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


def in_ci() -> bool:
    """``CI=true`` (what CI services set): a missing tool fails the run instead of skipping its tests."""
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def require_chromium():
    """Every browser test starts here: Playwright's sync API and the chromium to launch, as
    ``(sync_api, executable)``. Without Debian's chromium (``pixviz.util.browser.CHROMIUM``, or
    ``$PIXVIZ_CHROMIUM``) or Playwright the test is skipped, with the reason; under ``CI=true`` it fails instead,
    so that a CI image without a browser cannot pass by skipping every browser test."""
    import pytest

    from pixviz.util import browser

    exe = Path(os.environ.get("PIXVIZ_CHROMIUM") or browser.CHROMIUM)
    problem = None
    if not exe.is_file():
        problem = f"chromium not found at {exe} (Debian's chromium package, or set PIXVIZ_CHROMIUM)"
    else:
        try:
            import playwright.sync_api as sync_api
        except ImportError as e:
            problem = f"playwright (python) is not installed: {e}"
    if problem is not None:
        if in_ci():
            pytest.fail(f"browser test under CI=true: {problem}", pytrace=False)
        pytest.skip(problem)
    return sync_api, str(exe)


def depth_oracle(scene, name: str, *, stride: int = 16, noise: float = 0.01, seed: int = 0, random_heat: bool = True):
    """Network outputs from GT depth: exact scene coordinates plus noise at stride cells; sky cells get no heat,
    the others a random score (``random_heat``) or 1."""
    import numpy as np

    from pixviz.core.prediction import Prediction
    from pixviz.data.geometry import unproject

    cam, pose, depth = scene.camera(name), scene.pose(name), scene.depth(name)
    h, w = cam.height // stride, cam.width // stride
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    uv = np.stack([(jj + 0.5) * stride, (ii + 0.5) * stride], -1).astype(np.float64)
    d = depth[uv[..., 1].astype(int), uv[..., 0].astype(int)].astype(np.float64)
    ok = np.isfinite(d) & (d > 0)
    xyz = np.zeros((h, w, 3))
    xyz[ok] = unproject(cam, pose, uv[ok], d[ok])
    rng = np.random.default_rng(seed)
    xyz[ok] += rng.normal(0, noise, (ok.sum(), 3))
    heat = np.where(ok, rng.random((h, w)) if random_heat else 1.0, 0.0).astype(np.float32)
    return Prediction(heat, xyz.astype(np.float32), uv, network_ms=1.0)
