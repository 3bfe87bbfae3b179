"""Running a trained network on one image, and the image preparation that training shares.

Pixel convention (SPEC.md): the origin is the top-left corner of the top-left pixel, pixel centres at +0.5.
An original image of ``W x H`` is resized to ``W_in x H_in`` with ``H_in = conf.input_height`` and ``W_in`` the
aspect-preserving width rounded to a multiple of the output stride, so the two axes have their own factors
``sx = W_in / W`` and ``sy = H_in / H``. ``cv2.resize`` maps continuous coordinates linearly (``u_in = sx * u``).
Output cell ``(i, j)`` stands for the network-input pixel ``((j + 0.5) * stride, (i + 0.5) * stride)``, hence for
the original pixel ``((j + 0.5) * stride / sx, (i + 0.5) * stride / sy)``: :attr:`Prediction.uv_hw2`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from pixviz.core.backbone import XFeatMaps
from pixviz.core.network import NetConfig, PixSelectNet, patches_at_cells
from pixviz.core.prediction import Prediction
from pixviz.util.errors import PixvizError

_logger = logging.getLogger(__name__)


@dataclass
class PreparedImage:
    """An image resized for the network.

    Attributes:
        rgb_hw3: The resized image, uint8 RGB, ``H_in x W_in``.
        scale_xy: ``(sx, sy)``: network-input pixels per original pixel along x and y.
        orig_size: ``(W, H)`` of the original image.
    """

    rgb_hw3: np.ndarray
    scale_xy: tuple[float, float]
    orig_size: tuple[int, int]

    @property
    def size(self) -> tuple[int, int]:
        """``(W_in, H_in)``."""
        return self.rgb_hw3.shape[1], self.rgb_hw3.shape[0]

    def tensor(self) -> torch.Tensor:
        """``3 x H_in x W_in`` float32 in [0, 1]."""
        return to_tensor(self.rgb_hw3)


def input_size(width: int, height: int, conf: NetConfig) -> tuple[int, int]:
    """``(W_in, H_in)`` for an original image of ``width x height``."""
    s = conf.output_stride
    h_in = conf.input_height
    w_in = max(s, int(round(width * h_in / height / s)) * s)
    return w_in, h_in


def prepare_image(rgb_HW3_uint8: np.ndarray, conf: NetConfig) -> PreparedImage:
    """Resize an RGB uint8 image for the network (area filter when shrinking, bilinear when enlarging)."""
    rgb = np.asarray(rgb_HW3_uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected an HxWx3 uint8 RGB image, got {rgb.shape} {rgb.dtype}")
    H, W = rgb.shape[:2]
    w_in, h_in = input_size(W, H, conf)
    if (w_in, h_in) == (W, H):
        out = np.ascontiguousarray(rgb)
    else:
        interp = cv2.INTER_AREA if w_in * h_in < W * H else cv2.INTER_LINEAR
        out = cv2.resize(rgb, (w_in, h_in), interpolation=interp)
    return PreparedImage(out, (w_in / W, h_in / H), (W, H))


def to_tensor(rgb_hw3_uint8: np.ndarray) -> torch.Tensor:
    """``3 x H x W`` float32 in [0, 1] from uint8 RGB."""
    return torch.from_numpy(np.ascontiguousarray(rgb_hw3_uint8)).permute(2, 0, 1).float().div_(255.0)


def cell_centers(h: int, w: int, stride: int, scale_xy: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """``(h, w, 2)`` float64: the pixel (COLMAP convention) each output cell stands for.

    In network-input pixels with ``scale_xy = (1, 1)``; in original pixels with the image's ``(sx, sy)``.
    """
    sx, sy = scale_xy
    u = (np.arange(w, dtype=np.float64) + 0.5) * stride / sx
    v = (np.arange(h, dtype=np.float64) + 0.5) * stride / sy
    return np.stack(np.meshgrid(u, v, indexing="xy"), axis=-1)


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``auto`` is CUDA when available, else CPU."""
    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise PixvizError("--device cuda was asked for but no CUDA device is available")
    return torch.device(device)


def predict(model: PixSelectNet, rgb_HW3_uint8: np.ndarray, *, device: str | torch.device | None = None,
            lazy: bool = True) -> Prediction:
    """Heatmap and scene coordinates of one original-resolution RGB image.

    Args:
        model: A network (put in eval mode by the caller, as :func:`pixviz.core.checkpoint.load_checkpoint` does).
        rgb_HW3_uint8: The image as read (any size).
        device: Where to run; default: where the model's weights are.
        lazy: With a coordinate head, run it only on the cells asked for (:meth:`Prediction.coords_at`); all
            cells are computed when ``coords_hw3`` is first read.
    """
    dev = next(model.parameters()).device if device is None else resolve_device(device)
    if next(model.parameters()).device != dev:
        model.to(dev)
    prep = prepare_image(rgb_HW3_uint8, model.conf)
    backbone_fn = None
    with torch.inference_mode():
        t0 = time.perf_counter()
        image_13HW = prep.tensor().unsqueeze(0).to(dev)
        if model.coord_head is not None and lazy:
            hidden_1Chw, feats = model.coord_features(image_13HW, backbone_heads=False)
            h, w = hidden_1Chw.shape[-2:]
            heatmap_hw = model.heatmap(feats, h, w)[0, 0].float().cpu().numpy()
            if model.backbone is not None:
                backbone_fn = _backbone_heads(model, feats, prep)
            coords_hw3 = None
            coords_fn = _head_at_cells(model, hidden_1Chw)
        else:
            heatmap_B1hw, coords_B3hw = model(image_13HW)
            heatmap_hw = heatmap_B1hw[0, 0].float().cpu().numpy()
            coords_hw3 = np.ascontiguousarray(coords_B3hw[0].permute(1, 2, 0).float().cpu().numpy(), dtype=np.float32)
            coords_fn = None
        network_ms = (time.perf_counter() - t0) * 1000.0
    h, w = heatmap_hw.shape
    uv_hw2 = cell_centers(h, w, model.conf.output_stride, prep.scale_xy)
    return Prediction(np.ascontiguousarray(heatmap_hw, dtype=np.float32), coords_hw3, uv_hw2, network_ms,
                      coords_fn=coords_fn, backbone_fn=backbone_fn)


def _backbone_heads(model: PixSelectNet, feats: dict[str, torch.Tensor], prep: PreparedImage):
    """A function giving the pretrained backbone's reliability map and its :class:`XFeatMaps` from the forward's
    features, running the backbone's own heads then (the strategies that read neither never pay for them)."""

    keep = {k: feats[k] for k in ("feats_B64hw", "gray_B1HW")}  # what the heads and the maps read, no more

    def run() -> tuple[np.ndarray, XFeatMaps]:
        with torch.inference_mode():
            out = {**keep, **model.backbone.heads(keep)}
        reliability_hw = out["reliability_B1hw"][0, 0].float().cpu().numpy()
        return reliability_hw, XFeatMaps.from_backbone({k: v.cpu() for k, v in out.items()}, prep.scale_xy, prep.size)

    return run


def _head_at_cells(model: PixSelectNet, hidden_1Chw: torch.Tensor):
    """A function of flat cell indices running the coordinate head on those cells only (cell i*w + j), their
    neighbourhoods gathered for those cells only."""

    def coords_at(cells_N: np.ndarray) -> np.ndarray:
        # each distinct cell once: a cell holds several of a query's keypoints (guided's, 8 x 8 pixels a cell)
        cells_U, back_N = np.unique(np.asarray(cells_N, dtype=np.int64), return_inverse=True)
        idx = torch.from_numpy(cells_U).to(hidden_1Chw.device)
        with torch.inference_mode():
            feat_UD = patches_at_cells(hidden_1Chw, idx, model.conf.head_patch, model.conf.head_dilation)
            return model.head_coords(feat_UD).float().cpu().numpy()[back_N.reshape(-1)]

    return coords_at
