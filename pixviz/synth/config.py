"""Settings of the synthetic scene generator and its named presets (no heavy imports here: the CLI reads it)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal


@dataclass(frozen=True)
class SynthConfig:
    """What ``pixviz synth`` renders and how it maps it.

    Image counts are ``sequences x frames``; train and test are separate walks (test poses are never train poses).
    """

    seed: int = 0
    width: int = 640
    height: int = 480
    hfov_deg: float = 60.0
    # Known radial lens distortion k1: 0 renders through a PINHOLE camera, otherwise through a SIMPLE_RADIAL one
    # with this k1 (the rays come from camera.cam_from_img, so the images are truly distorted).
    distortion: float = 0.0
    n_train_seqs: int = 6
    train_per_seq: int = 50
    n_test_seqs: int = 4
    test_per_seq: int = 25
    # How a test walk relates to the train walks: "follow" re-walks a stretch of train walk j (Cambridge Landmarks
    # style: the same street, another day), up to ``test_offset`` metres to the side, looking about the same way;
    # "free" starts near the middle of train walk j and goes its own way (views up to ~10 m from any train view,
    # beyond what a scene-coordinate regressor trained on CPU interpolates: see docs/training.md).
    test_walks: Literal["follow", "free"] = "follow"
    test_offset: float = 3.0
    # Distance walked between frames (metres) and the camera height of the walker.
    step: float = 0.8
    eye_height: float = 1.6
    # Samples per pixel along each axis (box filter); odd values put one sample on the pixel centre, even ones
    # cast one more ray there for depth and semantics.
    supersample: int = 2
    # Texture density of the facades (texels per metre).
    facade_ppm: float = 48.0
    # Moving occluders per image (drawn uniformly in [0, max]).
    max_people: int = 8
    max_cars: int = 2
    # Per-image exposure gain in [1 - exposure, 1 + exposure] and sensor noise (std, in 8-bit levels).
    exposure: float = 0.15
    noise: float = 1.0
    # Run the mapping step (pycolmap SIFT + matching + triangulation with the known poses) after rendering.
    map: bool = True
    matcher: Literal["exhaustive", "sequential", "poses"] = "poses"
    num_neighbors: int = 15
    max_num_features: int = 8192


PRESETS: dict[str, SynthConfig] = {
    "tiny": SynthConfig(width=320, height=240, n_train_seqs=4, train_per_seq=10, n_test_seqs=2, test_per_seq=6,
                        step=1.2, supersample=3, facade_ppm=40.0, max_people=5, max_cars=1, matcher="exhaustive"),
    "default": SynthConfig(),
}


def preset(name: str, **changes) -> SynthConfig:
    """A named preset with some fields replaced."""
    return replace(PRESETS[name], **changes)
