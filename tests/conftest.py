"""Session fixtures shared by the test modules."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny synthetic scene (seed 0), rendered and mapped once per test session."""
    from pixviz.synth import generate
    from pixviz.synth.config import preset

    out = tmp_path_factory.mktemp("synth") / "tiny"
    return generate.main(preset("tiny", seed=0), out)
