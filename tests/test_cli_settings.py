"""Numeric settings of localize, compare, record and view are checked before any work, as the viewer checks its own:
a bad value is one line naming it, exit code 2, and nothing written."""

import pytest

from pixviz.core.pnp import PnPConfig, pnp_problem
from pixviz.core.selection import SelectConfig, select_problem
from pixviz.viewer.compute import Settings, validate

from .helpers import run_cli

BAD = [
    (["--nms", "-1"], "NMS radius -1 < 0"),
    (["--max-kps", "0"], "max keypoints 0 < 1"),
    (["--threshold", "nan"], "threshold is not a number"),
    (["--dense-count", "0"], "dense count 0 < 1"),
    (["--low-band", "-0.1"], "low band -0.1"),
    (["--guided-ratio", "1.5"], "guided ratio 1.5"),
    (["--guided-radius", "-2"], "guided radius -2.0"),
    (["--guided-max-kps", "0"], "guided max keypoints 0"),
    (["--guided-candidates", "-1"], "guided candidates -1"),
    (["--sift-max-size", "0"], "SIFT max size 0"),
    (["--reproj-threshold", "-1"], "reprojection threshold -1.0 must be >= 0 (0: the strategy's own)"),
    (["--iterations", "0"], "RANSAC iterations 0 < 1"),
    (["--confidence", "1"], "RANSAC confidence 1.0"),
]


@pytest.mark.parametrize("command", ["localize", "compare", "record"])
def test_a_bad_setting_is_one_line_and_exit_2(tmp_path, capsys, command):
    from pixviz.cli import main

    scene, ckpt = tmp_path / "scene", tmp_path / "x.pt"  # never opened: the settings are checked first
    scene.mkdir()
    ckpt.write_bytes(b"")
    out = tmp_path / ("out.rrd" if command == "record" else "out")
    for args, reason in BAD:
        assert main([command, str(scene), str(ckpt), "--out", str(out), *args]) == 2, args
        err = capsys.readouterr().err
        assert err == f"pixviz {command}: error: invalid setting: {reason}" + err.split(reason, 1)[1], err
        assert len(err.strip().splitlines()) == 1 and not out.exists(), err
    proc = run_cli(command, scene, ckpt, "--out", out, *BAD[0][0])  # the same from the shell: exit code 2
    assert proc.returncode == 2 and "invalid setting: NMS radius -1 < 0" in proc.stderr


def test_the_viewer_and_the_commands_share_one_check():
    assert select_problem(SelectConfig()) is None and pnp_problem(PnPConfig()) is None
    bad = SelectConfig(guided_ratio=0.0)
    assert validate(Settings(select=bad)) == select_problem(bad) == "guided ratio 0.0 must lie in (0, 1]"
    assert validate(Settings(pnp=PnPConfig(confidence=0.0))).startswith("RANSAC confidence")
    assert select_problem(SelectConfig(strategy="nope")) == "unknown strategy 'nope'"  # type: ignore[arg-type]
