"""What the network gives for one image (no torch here: the localizer, viewer and tests build these too)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

CoordsFn = Callable[[np.ndarray], np.ndarray]  # flat cell indices (N,) -> scene coordinates (N, 3) float32
BackboneFn = Callable[[], tuple[np.ndarray, object]]  # -> (reliability_hw, backbone_maps), computed on first read


class Prediction:
    """Network outputs for one image, at the output resolution (h, w).

    Attributes:
        heatmap_hw: Reliability in [0, 1].
        coords_hw3: Scene coordinates (scene frame) of every cell. With a coordinate head they can be lazy: the
            network gives ``coords_fn`` instead, :meth:`coords_at` runs the head on the cells asked for (the few
            hundred a selection keeps), and reading ``coords_hw3`` computes all cells once.
        uv_hw2: Pixel coordinates in the original image (COLMAP convention) of each output cell's centre.
        network_ms: Forward time (the dense coordinates' time is added when they are computed).
        reliability_hw: A pretrained backbone's own reliability map (XFeat's), None for the own encoder.
        backbone_maps: The xfeat backbone's maps (a :class:`pixviz.core.backbone.XFeatMaps`, at the network's input
            size), from which XFeat's keypoints and descriptors come without another forward; None otherwise.
            Both are lazy as the coordinates can be: ``backbone_fn`` runs the backbone's own heads when either is
            first read (most strategies never read them), its time added to ``network_ms``.
    """

    def __init__(self, heatmap_hw: np.ndarray, coords_hw3: np.ndarray | None, uv_hw2: np.ndarray,
                 network_ms: float = 0.0, *, coords_fn: CoordsFn | None = None,
                 backbone_fn: BackboneFn | None = None) -> None:
        if coords_hw3 is None and coords_fn is None:
            raise ValueError("a Prediction needs coords_hw3 or coords_fn")
        self.heatmap_hw = heatmap_hw
        self._coords_hw3 = coords_hw3
        self.uv_hw2 = uv_hw2
        self.network_ms = network_ms
        self.coords_fn = coords_fn
        self._reliability_hw: np.ndarray | None = None
        self._backbone_maps: object | None = None
        self._backbone_fn = backbone_fn

    @property
    def coords_hw3(self) -> np.ndarray:
        if self._coords_hw3 is None:
            h, w = self.heatmap_hw.shape
            t0 = time.perf_counter()
            self._coords_hw3 = np.asarray(self.coords_fn(np.arange(h * w)), dtype=np.float32).reshape(h, w, 3)
            self.network_ms += (time.perf_counter() - t0) * 1e3
        return self._coords_hw3

    def _run_backbone_fn(self) -> None:
        if self._backbone_fn is not None:
            t0 = time.perf_counter()
            self._reliability_hw, self._backbone_maps = self._backbone_fn()
            self._backbone_fn = None
            self.network_ms += (time.perf_counter() - t0) * 1e3

    @property
    def reliability_hw(self) -> np.ndarray | None:
        self._run_backbone_fn()
        return self._reliability_hw

    @property
    def backbone_maps(self) -> object | None:
        self._run_backbone_fn()
        return self._backbone_maps

    @property
    def coords_dense(self) -> bool:
        """Whether every cell's coordinates are computed already."""
        return self._coords_hw3 is not None

    def coords_at(self, cells_N: np.ndarray) -> np.ndarray:
        """Coordinates ``(N, 3)`` of flat cell indices: only those cells run through the head when lazy."""
        cells_N = np.asarray(cells_N, dtype=np.int64)
        if len(cells_N) == 0:
            return np.zeros((0, 3), np.float32)
        if self._coords_hw3 is not None:
            return self._coords_hw3.reshape(-1, 3)[cells_N]
        return np.asarray(self.coords_fn(cells_N), dtype=np.float32).reshape(-1, 3)

    def __repr__(self) -> str:
        h, w = self.heatmap_hw.shape
        return f"Prediction({h}x{w}, coords {'every cell' if self.coords_dense else 'lazy'}, {self.network_ms:.1f} ms)"
