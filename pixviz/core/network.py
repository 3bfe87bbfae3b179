"""The PixSelect network: one encoder, two decoder branches (reliability heatmap, scene coordinates).

The encoder is DispNet's contractive part (Mayer et al. 2016): ``conv1`` 7x7/2, ``conv2`` 5x5/2, ``conv3a`` 5x5/2,
``conv3b``, ``conv4a``/2, ``conv4b``, ``conv5a``/2, ``conv5b``, ``conv6a``/2, ``conv6b`` (3x3 unless said).
Each branch replicates DispNet's expanding part (``upconvN`` 4x4/2 transposed conv, then ``iconvN`` 3x3 on the
concatenation with the encoder's skip at that level), without side predictions, and stops at the configured
output stride (DispNet's last prediction ``pr1`` is at stride 2); one final 3x3 layer per branch.

- Heatmap branch: ReLU inside, 1 channel, a sigmoid at the end so the output lies in [0, 1].
- Coordinate branch: ELU inside, 3 channels: an offset from the scene's mean in units of the scene's scale;
  :meth:`PixSelectNet.forward` returns ``mean + scale * offset``, coordinates in the scene frame. Mean and scale
  are buffers, so they travel with the weights in every checkpoint.

With ``backbone="xfeat"`` the encoder is XFeat's pretrained CNN (:mod:`pixviz.core.backbone`, frozen, stride 8) and
both branches are heads on its features: the heatmap a small convolutional :class:`HeatHead` on XFeat's fused
features, the coordinates a :class:`CoordHead` on its L2-normalized descriptors (``head_patch`` x ``head_patch``
cells). The backbone's weights come from the installed wheel, never from a checkpoint.

Input images are float RGB in [0, 1] (``B x 3 x H x W``); :func:`normalize_image` applies the mean/std inside
the forward. ``H`` and ``W`` should be multiples of the output stride (:func:`pixviz.core.inference.prepare_image`
sizes images so); the forward pads to a multiple of 64 internally and crops the outputs to
``(ceil(H / stride), ceil(W / stride))``. Output cell ``(i, j)`` stands for the input pixel at
``((j + 0.5) * stride, (i + 0.5) * stride)`` (COLMAP convention, origin at the top-left image corner).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from pixviz.core.backbone import XFEAT_CHANNELS, XFeatBackbone

_logger = logging.getLogger(__name__)

# ImageNet statistics: the usual choice for a from-scratch RGB network too.
IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)

# DispNet's contractive part: (name, kernel, stride) per layer; widths come from the config.
ENCODER_LAYERS = (
    ("conv1", 7, 2), ("conv2", 5, 2), ("conv3a", 5, 2), ("conv3b", 3, 1), ("conv4a", 3, 2), ("conv4b", 3, 1),
    ("conv5a", 3, 2), ("conv5b", 3, 1), ("conv6a", 3, 2), ("conv6b", 3, 1),
)
# Skip feature per decoder level (level k = stride 2**k): the encoder layer whose output has that stride.
_SKIP_AT_LEVEL = {5: "conv5b", 4: "conv4b", 3: "conv3b", 2: "conv2", 1: "conv1"}
ENCODER_STRIDE = 64  # conv6b
# The smaller copies of the image that XFeat also runs on for `head_features="pyramid"` (docs/mapping.md, B15-B16).
_XFEAT_PYRAMID = (0.5,)
# The encoder layers that `head_features="pyramid"` reads for each output stride: the last of each stride from the
# output stride down to 64.
_PYRAMID_LEVELS = {s: tuple(n for lv, n in ((3, "conv3b"), (4, "conv4b"), (5, "conv5b"), (6, "conv6b"))
                            if 2 ** lv >= s) for s in (2, 4, 8, 16, 32)}


@dataclass(frozen=True)
class NetConfig:
    """Architecture of a :class:`PixSelectNet`.

    Attributes:
        name: The preset's name (``tiny``, ``cpu``, ``paper``) or a variant's.
        encoder_widths: Output channels of conv1, conv2, conv3a, conv3b, conv4a, conv4b, conv5a, conv5b, conv6a,
            conv6b (DispNet: 64, 128, 256, 256, 512, 512, 512, 512, 1024, 1024).
        decoder_widths: Channels of upconv5/iconv5, upconv4/iconv4, upconv3/iconv3, upconv2/iconv2,
            upconv1/iconv1 (DispNet: 512, 256, 128, 64, 32); only the levels down to the output stride are built.
        output_stride: Input pixels per output cell: 2, 4, 8, 16 or 32.
        input_height: Images are resized to this height (aspect kept, width rounded to the output stride).
        encoder_act: Activation of the shared encoder: ``elu`` or ``relu``.
        head_width: 0: the coordinate branch's final 3x3 layer gives the coordinates (end-to-end training). > 0:
            a per-cell MLP of this width (:class:`CoordHead`) reads the branch's last hidden layer on a
            ``head_patch`` x ``head_patch`` neighbourhood instead: the head that buffer mapping trains
            (:mod:`pixviz.train`) on the frozen rest of the network.
        head_layers: Hidden layers of that MLP.
        head_patch: Side of the neighbourhood of cells it reads (odd).
        head_standardize: The head standardizes each input by the buffer's mean and spread.
        backbone: ``own`` (the DispNet encoder above, trained here) or ``xfeat`` (pretrained, frozen: the widths are
            empty, the output stride 8, and ``head_width`` > 0).
        heat_width: Channels of the :class:`HeatHead` on a pretrained backbone.
        head_dilation: Cells between the neighbours the head reads (a wider context at the same input size).
        head_features: What the head reads at a cell: ``coord`` (the coordinate branch's last hidden layer) or
            ``pyramid`` (that, the heatmap branch's, and every encoder level from stride 8 down, upsampled
            bilinearly to the output grid: more context per cell). On the xfeat backbone: ``coord`` its descriptors,
            ``pyramid`` those and the descriptors of the half-size image, resized to the same grid.
    """

    name: str
    encoder_widths: tuple[int, ...]
    decoder_widths: tuple[int, ...]
    output_stride: int = 8
    input_height: int = 240
    encoder_act: str = "elu"
    head_width: int = 0
    head_layers: int = 3
    head_patch: int = 3
    head_features: str = "coord"
    head_standardize: bool = False
    backbone: str = "own"
    heat_width: int = 64
    head_dilation: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "encoder_widths", tuple(int(w) for w in self.encoder_widths))
        object.__setattr__(self, "decoder_widths", tuple(int(w) for w in self.decoder_widths))
        if self.backbone not in ("own", "xfeat"):
            raise ValueError(f"backbone must be own or xfeat, not {self.backbone!r}")
        if self.backbone == "xfeat":
            if self.encoder_widths or self.decoder_widths or self.output_stride != 8 or self.head_width <= 0:
                raise ValueError("the xfeat backbone needs empty widths, output_stride 8 and head_width > 0")
            if self.heat_width < 1 or self.head_layers < 1 or self.head_patch % 2 == 0:
                raise ValueError("heat_width must be >= 1, head_layers >= 1 and head_patch odd")
            if self.head_features not in ("coord", "pyramid"):
                raise ValueError(f"head_features must be coord or pyramid, not {self.head_features!r}")
            return
        if len(self.encoder_widths) != len(ENCODER_LAYERS):
            raise ValueError(f"encoder_widths needs {len(ENCODER_LAYERS)} values")
        if self.output_stride not in (2, 4, 8, 16, 32):
            raise ValueError(f"output_stride must be 2, 4, 8, 16 or 32, not {self.output_stride}")
        if len(self.decoder_widths) < self.num_decoder_levels:
            raise ValueError(f"output stride {self.output_stride} needs {self.num_decoder_levels} decoder widths")
        if self.input_height % self.output_stride:
            raise ValueError("input_height must be a multiple of output_stride")
        if self.encoder_act not in ("elu", "relu"):
            raise ValueError(f"encoder_act must be elu or relu, not {self.encoder_act!r}")
        if self.head_dilation < 1:
            raise ValueError("head_dilation must be >= 1")
        if self.head_width < 0 or self.head_layers < 1 or self.head_patch < 1 or self.head_patch % 2 == 0:
            raise ValueError("head_width must be >= 0, head_layers >= 1 and head_patch odd")
        if self.head_features not in ("coord", "pyramid"):
            raise ValueError(f"head_features must be coord or pyramid, not {self.head_features!r}")

    @property
    def num_decoder_levels(self) -> int:
        """upconv/iconv pairs per branch: from stride 64 down to the output stride."""
        return 6 - int(math.log2(self.output_stride))

    def to_dict(self) -> dict[str, Any]:
        """Plain types only (lists, ints, strings): safe for ``torch.load(weights_only=True)`` and JSON."""
        d = dataclasses.asdict(self)
        d["encoder_widths"] = list(self.encoder_widths)
        d["decoder_widths"] = list(self.decoder_widths)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown network config fields {sorted(unknown)}")
        return cls(**d)

    def replace(self, **changes: Any) -> NetConfig:
        return dataclasses.replace(self, **changes)


DISPNET_ENCODER = (64, 128, 256, 256, 512, 512, 512, 512, 1024, 1024)
DISPNET_DECODER = (512, 256, 128, 64, 32)

CONFIGS: dict[str, NetConfig] = {
    # The paper's network: DispNet widths, 480 px input, output at DispNet's last prediction (stride 2).
    "paper": NetConfig("paper", DISPNET_ENCODER, DISPNET_DECODER, output_stride=2, input_height=480),
    # Narrow and coarse, for minutes of training on a laptop CPU (see docs/training.md for the measurements).
    "cpu": NetConfig("cpu", (16, 32, 64, 64, 96, 96, 128, 128, 192, 192), (128, 96, 64, 32, 16),
                     output_stride=8, input_height=240),
    # For tests: a few thousand parameters' worth of compute.
    "tiny": NetConfig("tiny", (8, 8, 16, 16, 16, 16, 24, 24, 32, 32), (24, 16, 16, 8, 8),
                      output_stride=8, input_height=96),
    # XFeat's pretrained CNN (frozen) under both heads, at the input size XFeat was trained for (VGA).
    "xfeat": NetConfig("xfeat", (), (), output_stride=8, input_height=480, backbone="xfeat", head_width=512,
                       head_layers=3, head_patch=3),
}


def get_config(name: str) -> NetConfig:
    try:
        return CONFIGS[name]
    except KeyError:
        raise ValueError(f"unknown network config {name!r} (known: {', '.join(CONFIGS)})") from None


def normalize_image(image_B3HW: torch.Tensor) -> torch.Tensor:
    """RGB in [0, 1] to zero mean, unit variance (per channel, ImageNet statistics)."""
    mean = torch.tensor(IMAGE_MEAN, dtype=image_B3HW.dtype, device=image_B3HW.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGE_STD, dtype=image_B3HW.dtype, device=image_B3HW.device).view(1, 3, 1, 1)
    return (image_B3HW - mean) / std


def _act(kind: str) -> nn.Module:
    return nn.ELU(inplace=True) if kind == "elu" else nn.ReLU(inplace=True)


class _Branch(nn.Module):
    """DispNet's expanding part down to one output stride, then one final 3x3 layer."""

    def __init__(self, conf: NetConfig, enc_width: dict[str, int], out_channels: int, act: str) -> None:
        super().__init__()
        self.levels = list(range(5, 5 - conf.num_decoder_levels, -1))  # e.g. [5, 4, 3] for stride 8
        self.upconv = nn.ModuleList()
        self.iconv = nn.ModuleList()
        c_in = enc_width["conv6b"]
        for k, level in enumerate(self.levels):
            w = conf.decoder_widths[k]
            self.upconv.append(nn.Sequential(nn.ConvTranspose2d(c_in, w, 4, stride=2, padding=1), _act(act)))
            skip = enc_width[_SKIP_AT_LEVEL[level]]
            self.iconv.append(nn.Sequential(nn.Conv2d(w + skip, w, 3, padding=1), _act(act)))
            c_in = w
        self.final = nn.Conv2d(c_in, out_channels, 3, padding=1)

    @property
    def hidden_channels(self) -> int:
        return self.final.in_channels

    def hidden(self, feats: dict[str, torch.Tensor]) -> torch.Tensor:
        """The last hidden layer (the input of ``final``), at the output stride."""
        x = feats["conv6b"]
        for level, up, icv in zip(self.levels, self.upconv, self.iconv):
            x = icv(torch.cat([up(x), feats[_SKIP_AT_LEVEL[level]]], dim=1))
        return x

    def forward(self, feats: dict[str, torch.Tensor]) -> torch.Tensor:
        x = self.hidden(feats)
        # The output layer in float32 even under bf16 autocast: coordinates need more than bf16's 3 digits.
        with torch.autocast(x.device.type, enabled=False):
            return self.final(x.float())


def patch_at(hidden_BChw: torch.Tensor, uv_BK2: torch.Tensor, stride: int, patch: int,
             dilation: int = 1) -> torch.Tensor:
    """``(B, K, C * patch**2)``: bilinear reads of a map on a ``patch`` x ``patch`` grid of cells (``dilation``
    cells apart) around input-pixel positions, in :func:`torch.nn.functional.unfold`'s order (channel, then row,
    then column); border values outside. At cell centres this equals :func:`unfold_patches` exactly: the buffer
    and inference read alike."""
    h, w = hidden_BChw.shape[-2:]
    r = patch // 2
    d = torch.arange(-r, r + 1, dtype=uv_BK2.dtype, device=uv_BK2.device) * (stride * dilation)
    dy, dx = torch.meshgrid(d, d, indexing="ij")
    uv_BKP2 = uv_BK2[:, :, None, :] + torch.stack([dx.reshape(-1), dy.reshape(-1)], -1)  # P = patch**2
    grid = torch.stack([2.0 * uv_BKP2[..., 0] / (stride * w) - 1.0, 2.0 * uv_BKP2[..., 1] / (stride * h) - 1.0], -1)
    out_BCKP = F.grid_sample(hidden_BChw, grid.to(hidden_BChw.dtype), mode="bilinear", padding_mode="border",
                             align_corners=False)
    B, C, K, P = out_BCKP.shape
    return out_BCKP.permute(0, 2, 1, 3).reshape(B, K, C * P)


def unfold_patches(hidden_BChw: torch.Tensor, patch: int, dilation: int = 1) -> torch.Tensor:
    """``(B, C * patch**2, h, w)``: every cell's ``patch`` x ``patch`` neighbourhood, ``dilation`` cells apart
    (border cells replicated)."""
    B, C, h, w = hidden_BChw.shape
    r = (patch // 2) * dilation
    if r == 0:
        return hidden_BChw
    padded = F.pad(hidden_BChw, (r, r, r, r), mode="replicate")
    return F.unfold(padded, patch, dilation=dilation).view(B, C * patch * patch, h, w)


def patches_at_cells(hidden_1Chw: torch.Tensor, cells_N: torch.Tensor, patch: int, dilation: int = 1) -> torch.Tensor:
    """``(N, C * patch**2)``: :func:`unfold_patches` of flat cells ``i * w + j`` only (the same values: replicated
    borders are clamped indices), for a query that needs a few hundred of its thousands of cells."""
    _, C, h, w = hidden_1Chw.shape
    r = patch // 2
    d = torch.arange(-r, r + 1, device=cells_N.device) * dilation
    rows = ((cells_N // w)[:, None, None] + d[None, :, None]).clamp_(0, h - 1)  # (N, patch, 1)
    cols = ((cells_N % w)[:, None, None] + d[None, None, :]).clamp_(0, w - 1)  # (N, 1, patch)
    # gathered from the (h, w, C) view: each cell's C values contiguous, several times faster than gathering each
    # channel's plane (the same values)
    hwC = hidden_1Chw[0].permute(1, 2, 0)
    return hwC[rows, cols].permute(0, 3, 1, 2).reshape(len(cells_N), C * patch * patch)


def coord_head_macs(in_dim: int, width: int, layers: int) -> int:
    """Multiply-adds of one row through a :class:`CoordHead` of that shape: what a training step costs per row on a
    CPU."""
    return in_dim * width + (layers - 1) * width * width + width * 3


class CoordHead(nn.Module):
    """A per-cell MLP from a neighbourhood of hidden features to a scene-coordinate offset (ACE's head, as
    ``Linear`` layers on ``(N, D)`` rows: the same as 1x1 convolutions, and it runs on any subset of cells)."""

    def __init__(self, in_dim: int, width: int, layers: int, *, standardize: bool = False) -> None:
        super().__init__()
        dims = [in_dim] + [width] * layers
        self.hidden = nn.Sequential(*[m for a, b in zip(dims[:-1], dims[1:]) for m in (nn.Linear(a, b), nn.ReLU())])
        self.out = nn.Linear(width, 3)
        self.standardize = standardize
        if standardize:  # per-input statistics of the buffer (set by the fit): features of unlike scales
            self.register_buffer("in_mean", torch.zeros(in_dim))
            self.register_buffer("in_std", torch.ones(in_dim))

    @property
    def macs_per_row(self) -> int:
        """:func:`coord_head_macs` of this head."""
        return coord_head_macs(self.hidden[0].in_features, self.out.in_features, len(self.hidden) // 2)

    def forward(self, feat_ND: torch.Tensor) -> torch.Tensor:
        with torch.autocast(feat_ND.device.type, enabled=False):
            x = feat_ND.float()
            if self.standardize:
                x = (x - self.in_mean) / self.in_std
            return self.out(self.hidden(x))


class HeatHead(nn.Module):
    """The heatmap branch on a pretrained backbone: a 3x3 convolution for context, two 1x1, logits ``(B, 1, h, w)``."""

    def __init__(self, in_channels: int, width: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(in_channels, width, 3, padding=1), nn.ReLU(inplace=True),
                                 nn.Conv2d(width, width, 1), nn.ReLU(inplace=True), nn.Conv2d(width, 1, 1))

    def forward(self, feats_BChw: torch.Tensor) -> torch.Tensor:
        with torch.autocast(feats_BChw.device.type, enabled=False):
            return self.net(feats_BChw.float())


class PixSelectNet(nn.Module):
    """Encoder + heatmap branch + scene-coordinate branch.

    Args:
        conf: The architecture.
        coord_mean: Scene mean (3,) that the coordinate branch predicts offsets from.
        coord_scale: Scene scale: one unit of the branch's raw output in scene units.
    """

    def __init__(self, conf: NetConfig, coord_mean: torch.Tensor | None = None, coord_scale: float = 1.0) -> None:
        super().__init__()
        self.conf = conf
        self.coord_head: CoordHead | None = None
        self.backbone: nn.Module | None = None
        if conf.backbone == "own":
            enc_width = {}
            layers = []
            c_in = 3
            for (name, k, s), w in zip(ENCODER_LAYERS, conf.encoder_widths):
                conv = nn.Conv2d(c_in, w, k, stride=s, padding=k // 2)
                layers.append((name, nn.Sequential(conv, _act(conf.encoder_act))))
                enc_width[name] = w
                c_in = w
            self.encoder = nn.ModuleDict(layers)
            self.heatmap_branch = _Branch(conf, enc_width, 1, "relu")
            self.coord_branch = _Branch(conf, enc_width, 3, "elu")
        else:
            self.heat_head = HeatHead(XFEAT_CHANNELS, conf.heat_width)
        if conf.head_width:
            self.coord_head = CoordHead(self.head_channels * conf.head_patch ** 2, conf.head_width, conf.head_layers,
                                        standardize=conf.head_standardize)
        self.register_buffer("coord_mean", torch.zeros(3) if coord_mean is None else
                             torch.as_tensor(coord_mean, dtype=torch.float32).reshape(3).clone())
        self.register_buffer("coord_scale", torch.tensor(float(coord_scale), dtype=torch.float32))
        self._init_weights()
        if conf.backbone == "xfeat":  # after the init: its trained weights stay as they are
            self.backbone = XFeatBackbone()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)
        # Start the coordinate branch near the scene mean and the heatmap near 0.5.
        if self.conf.backbone == "own":
            nn.init.normal_(self.coord_branch.final.weight, std=1e-3)
            nn.init.normal_(self.heatmap_branch.final.weight, std=1e-3)
        else:
            nn.init.normal_(self.heat_head.net[-1].weight, std=1e-3)
        if self.coord_head is not None:
            for m in self.coord_head.modules():
                if isinstance(m, nn.Linear):
                    nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                    nn.init.zeros_(m.bias)
            nn.init.normal_(self.coord_head.out.weight, std=1e-3)

    @property
    def head_channels(self) -> int:
        """Channels per cell of :meth:`coord_features` (before the neighbourhood is unfolded)."""
        if self.conf.backbone == "xfeat":
            return XFEAT_CHANNELS * (1 + len(_XFEAT_PYRAMID) if self.conf.head_features == "pyramid" else 1)
        c = self.coord_branch.hidden_channels
        if self.conf.head_features == "pyramid":
            c += self.heatmap_branch.hidden_channels
            c += sum(w for (name, _, _), w in zip(ENCODER_LAYERS, self.conf.encoder_widths)
                     if name in _PYRAMID_LEVELS[self.conf.output_stride])
        return c

    def set_normalization(self, mean_3: Any, scale: float) -> None:
        self.coord_mean.copy_(torch.as_tensor(mean_3, dtype=torch.float32).reshape(3))
        self.coord_scale.fill_(float(scale))

    @property
    def output_stride(self) -> int:
        return self.conf.output_stride

    def encode(self, image_B3HW: torch.Tensor) -> dict[str, torch.Tensor]:
        x = normalize_image(image_B3HW)
        H, W = x.shape[-2:]
        pad_h, pad_w = (-H) % ENCODER_STRIDE, (-W) % ENCODER_STRIDE
        if pad_h or pad_w:
            x = F.pad(x, (0, pad_w, 0, pad_h))  # zeros = the mean colour; cropped away at the output
        feats = {}
        for name, layer in self.encoder.items():
            x = layer(x)
            feats[name] = x
        return feats

    def forward(self, image_B3HW: torch.Tensor, *, with_heatmap: bool = True
                ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """``(heatmap_B1hw in [0, 1], coords_B3hw in the scene frame)``; heatmap None if ``with_heatmap=False``.

        ``h = ceil(H / stride)``, ``w = ceil(W / stride)``.
        """
        H, W = image_B3HW.shape[-2:]
        s = self.conf.output_stride
        h, w = -(-H // s), -(-W // s)
        if self.coord_head is None:
            feats = self.encode(image_B3HW)
            offset_B3hw = self.coord_branch(feats)[..., :h, :w]
        else:
            hidden_BChw, feats = self.coord_features(image_B3HW)
            offset_B3hw = self.head_offsets(hidden_BChw)
        coords_B3hw = self.coord_mean.view(1, 3, 1, 1) + self.coord_scale * offset_B3hw
        heatmap_B1hw = self.heatmap(feats, h, w) if with_heatmap else None
        return heatmap_B1hw, coords_B3hw

    def heatmap(self, feats: dict[str, torch.Tensor], h: int, w: int) -> torch.Tensor:
        """The heatmap branch on the encoder's features: ``(B, 1, h, w)`` in [0, 1]."""
        if self.backbone is not None:
            return torch.sigmoid(self.heat_head(feats["feats_B64hw"])[..., :h, :w])
        return torch.sigmoid(self.heatmap_branch(feats)[..., :h, :w])

    def coord_features(self, image_B3HW: torch.Tensor, *, backbone_heads: bool = True
                       ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The coordinate branch's last hidden layer ``(B, C, h, w)`` (what :class:`CoordHead` reads), and the
        encoder's features (for the heatmap branch). ``backbone_heads=False``: a pretrained backbone's own heads
        are left for its ``heads`` method (see :meth:`XFeatBackbone.forward`)."""
        H, W = image_B3HW.shape[-2:]
        s = self.conf.output_stride
        h, w = -(-H // s), -(-W // s)
        if self.backbone is not None:
            gray_B1HW = image_B3HW.float().mean(dim=1, keepdim=True)  # what XFeat reads: resized once, not thrice
            feats = self.backbone(gray_B1HW, heads=backbone_heads)
            desc = feats["desc_B64hw"]
            if self.conf.head_features == "pyramid":  # XFeat on smaller copies too: more context per cell
                maps = [desc]
                for f in _XFEAT_PYRAMID:
                    small = F.interpolate(gray_B1HW, scale_factor=f, mode="bilinear", align_corners=False,
                                          antialias=True)
                    maps.append(F.interpolate(self.backbone(small, heads=False)["desc_B64hw"], size=desc.shape[-2:],
                                              mode="bilinear", align_corners=False))
                desc = torch.cat(maps, dim=1)
            return desc, feats
        feats = self.encode(image_B3HW)
        hidden = self.coord_branch.hidden(feats)
        if self.conf.head_features == "pyramid":
            size = hidden.shape[-2:]  # the padded grid: every level is resized to it, then all are cropped
            maps = [hidden, self.heatmap_branch.hidden(feats)]
            maps += [F.interpolate(feats[n], size=size, mode="bilinear", align_corners=False)
                     for n in _PYRAMID_LEVELS[s]]
            hidden = torch.cat(maps, dim=1)
        return hidden[..., :h, :w], feats

    def head_offsets(self, hidden_BChw: torch.Tensor) -> torch.Tensor:
        """The head on every cell: offsets ``(B, 3, h, w)`` from the scene mean, in units of the scene scale."""
        assert self.coord_head is not None
        B, _, h, w = hidden_BChw.shape
        x_ND = unfold_patches(hidden_BChw, self.conf.head_patch, self.conf.head_dilation).permute(0, 2, 3, 1).reshape(B * h * w, -1)
        return self.coord_head(x_ND).view(B, h, w, 3).permute(0, 3, 1, 2)

    def head_coords(self, feat_ND: torch.Tensor) -> torch.Tensor:
        """Scene coordinates ``(N, 3)`` of rows of head input (:func:`patch_at`'s output)."""
        assert self.coord_head is not None
        return self.coord_mean + self.coord_scale * self.coord_head(feat_ND)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def build_model(conf: NetConfig | str, coord_mean: Any = None, coord_scale: float = 1.0) -> PixSelectNet:
    if isinstance(conf, str):
        conf = get_config(conf)
    return PixSelectNet(conf, None if coord_mean is None else torch.as_tensor(coord_mean), coord_scale)


__all__ = ["CONFIGS", "CoordHead", "HeatHead", "NetConfig", "PixSelectNet", "build_model", "count_parameters",
           "get_config", "normalize_image", "patch_at", "patches_at_cells", "unfold_patches"]
