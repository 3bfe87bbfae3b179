"""What the network gives for one image (no torch here: the localizer, viewer and tests build these too)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Prediction:
    """Network outputs for one image, at the output resolution (h, w).

    Attributes:
        heatmap_hw: Reliability in [0, 1].
        coords_hw3: Scene coordinates (scene frame).
        uv_hw2: Pixel coordinates in the original image (COLMAP convention) of each output cell's centre.
        network_ms: Forward time.
    """

    heatmap_hw: np.ndarray
    coords_hw3: np.ndarray
    uv_hw2: np.ndarray
    network_ms: float = 0.0
