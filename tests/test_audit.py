"""Bugs an audit of the code found, each pinned by a test seen red before its fix."""

import numpy as np
import pytest
import torch

from pixviz.util.errors import PixvizError


def test_frames_refuses_a_zero_rate_in_one_line(tmp_path):
    import cv2

    from pixviz.data.video import FramesConfig
    from pixviz.data.video import main as frames

    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(5):
        w.write(np.full((48, 64, 3), 40 * i, np.uint8))
    w.release()
    for conf in (FramesConfig(fps=0), FramesConfig(fps=-1), FramesConfig(every=-2), FramesConfig(max_frames=0)):
        with pytest.raises(PixvizError, match="must be"):
            frames(conf, video, tmp_path / "scene")
    assert not (tmp_path / "scene").exists()


@pytest.mark.parametrize("host, loopback", [("127.0.0.1", True), ("127.0.0.2", True), ("localhost", True),
                                            ("::1", True), ("127.evil.example", False), ("0.0.0.0", False),
                                            ("192.168.1.2", False), ("", False)])
def test_is_loopback_takes_loopback_addresses_only(host, loopback):
    from pixviz.viewer.debugger import is_loopback

    assert is_loopback(host) is loopback


def test_a_checkpoint_whose_version_is_not_a_number_is_refused(tmp_path):
    from pixviz.core.checkpoint import read_checkpoint

    path = tmp_path / "v.pt"
    torch.save({"format": "pixviz-checkpoint", "version": "two", "model": {}, "net_config": {},
                "scene_fingerprint": "x"}, path)
    with pytest.raises(PixvizError, match="version") as e:
        read_checkpoint(path)
    assert str(path) in str(e.value)


def test_every_test_runs_under_a_timeout(request):
    """pytest-timeout is loaded and the suite has a global per-test limit (a hung test fails with its name)."""
    assert request.config.pluginmanager.hasplugin("timeout")
    assert 0 < float(request.config.getini("timeout")) <= 900
