"""The analysis scripts in examples/ whose figures the README quotes run as written (tiny scene, untrained net)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from tests.helpers import ROOT


def _run(script: str, *args) -> str:
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / script), *map(str, args)], capture_output=True,
                          text=True, env={**os.environ, "PIXVIZ_PROGRESS": "0"}, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_oracle_selection(tiny_scene, tiny_ckpt):
    out = _run("oracle_selection.py", tiny_scene, tiny_ckpt, "--every", "6")
    rows = re.findall(r"^(SfM cells|best 200|dense)\s*: median t (\S+), .* \((\d+) images\)$", out, re.M)
    assert [r[0] for r in rows] == ["SfM cells", "best 200", "dense"]
    assert all(int(r[2]) == 2 for r in rows)  # 12 test images, every 6th
    assert all(float(r[1]) >= 0 for r in rows)  # a pose error, or inf where PnP found none


def test_score_vs_error(tiny_scene, tiny_ckpt):
    out = _run("score_vs_error.py", tiny_scene, tiny_ckpt, "--every", "6")
    assert out.startswith("2 images")
    rho = float(re.search(r"Spearman\(score, coordinate error\), median over images: (\S+)", out).group(1))
    assert -1 <= rho <= 1
    counts = [int(c) for c in re.findall(r"^score \[.*[)\]]: +(\d+) cells", out, re.M)]
    assert len(counts) == 6 and sum(counts) > 0
