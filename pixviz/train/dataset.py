"""Training data: images decoded and resized once into memory, SfM targets, on-the-fly augmentation, batching.

For every train image with SfM observations, :class:`TrainingSet` keeps the network-input-size image (the same
:func:`pixviz.core.inference.prepare_image` that inference uses), the observations' pixels in network-input
coordinates, their 3D points, the pinhole intrinsics at that size and the world-to-camera pose.

Augmentation (:func:`make_sample`) is one affine warp of the image about its centre (scale ``s`` and in-plane
rotation ``theta``) plus colour jitter. The warp ``A`` moves the keypoints; the camera becomes
``K' = A K R_z^T`` and ``pose' = R_z pose``, where ``R_z`` is the 3D rotation by ``theta`` about the optical
axis, so that ``K' pose' X == A K pose X``: the 3D targets still project onto their (moved) keypoints.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from pixviz.core.inference import prepare_image
from pixviz.core.network import NetConfig
from pixviz.data.geometry import calibration_matrix
from pixviz.data.scene import Scene
from pixviz.util import progress
from pixviz.util.errors import PixvizError

_logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class AugmentConfig:
    """On-the-fly augmentation (SPEC.md: colour jitter, scale in [2/3, 3/2], rotation in [-30, 30] degrees)."""

    enabled: bool = True
    scale_min: float = 2.0 / 3.0
    scale_max: float = 1.5
    rotation_deg: float = 30.0
    brightness: float = 0.3  # factor in [1 - b, 1 + b]
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.05  # a rotation of the RGB cube about its grey axis, in turns


@dataclass
class TrainImage:
    """One train image at network-input size with its targets (float64 geometry, input pixels)."""

    name: str
    rgb_hw3: np.ndarray  # uint8
    uv_N2: np.ndarray  # observed keypoints (distorted, as the network sees them)
    uv_rep_N2: np.ndarray  # the same keypoints undistorted: what the pinhole K and pose project to
    xyz_N3: np.ndarray
    K_33: np.ndarray  # pinhole part of the camera, at input size
    pose_44: np.ndarray  # world-to-camera


@dataclass
class Sample:
    """One (augmented) training example."""

    rgb_hw3: np.ndarray  # float32 in [0, 1]
    uv_N2: np.ndarray
    uv_rep_N2: np.ndarray
    xyz_N3: np.ndarray
    K_33: np.ndarray
    pose_44: np.ndarray
    # The warp from the stored image to this one (input pixels): buffer mapping maps cells back through it.
    A_33: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))


@dataclass
class Batch:
    """Padded batch; keypoints padded to K with ``mask_BK``."""

    image_B3HW: torch.Tensor
    uv_BK2: torch.Tensor
    uv_rep_BK2: torch.Tensor
    xyz_BK3: torch.Tensor
    mask_BK: torch.Tensor
    K_B33: torch.Tensor
    pose_B44: torch.Tensor

    def to(self, device: torch.device, *, channels_last: bool = False) -> Batch:
        image = self.image_B3HW.to(device, non_blocking=True)
        if channels_last:
            image = image.contiguous(memory_format=torch.channels_last)
        return Batch(image, *(getattr(self, f).to(device, non_blocking=True) for f in
                              ("uv_BK2", "uv_rep_BK2", "xyz_BK3", "mask_BK", "K_B33", "pose_B44")))


def _load_one(scene: Scene, name: str, conf: NetConfig) -> TrainImage | None:
    uv, xyz, _ = scene.observations(name)
    if len(uv) == 0:
        return None
    prep = prepare_image(scene.load_rgb(name), conf)
    cam = scene.camera(name)
    if (cam.width, cam.height) != prep.orig_size:
        raise PixvizError(f"image is {prep.orig_size[0]}x{prep.orig_size[1]} but its camera says "
                          f"{cam.width}x{cam.height}", path=scene.image_path(name))
    sx, sy = prep.scale_xy
    S = np.diag([sx, sy, 1.0])
    K = calibration_matrix(cam)
    xy_n = np.asarray(cam.cam_from_img(np.ascontiguousarray(uv, dtype=np.float64)), dtype=np.float64)
    uv_rep = xy_n @ K[:2, :2].T + K[:2, 2]
    return TrainImage(name, prep.rgb_hw3, uv * [sx, sy], uv_rep * [sx, sy], xyz.astype(np.float64),
                      S @ K, scene.pose(name).matrix)


class TrainingSet:
    """The train split in memory.

    Args:
        scene: The scene (train images need SfM observations: run ``pixviz map`` first).
        conf: Network config (input size, output stride).
        names: Images to use (default: the train split).
    """

    def __init__(self, scene: Scene, conf: NetConfig, names: list[str] | None = None, *, threads: int = 2) -> None:
        self.conf = conf
        names = list(scene.train_names if names is None else names)
        if not names:
            raise PixvizError("the scene has no train images", path=scene.root)
        with ThreadPoolExecutor(max(1, threads)) as pool:
            loaded = list(progress.bar(pool.map(lambda n: _load_one(scene, n, conf), names), total=len(names),
                                       desc="load images", unit="img"))
        self.images = [im for im in loaded if im is not None]
        skipped = len(names) - len(self.images)
        if skipped:
            _logger.warning("%d of %d train images have no SfM observations and are skipped", skipped, len(names))
        if not self.images:
            raise PixvizError("no train image has SfM observations: map the scene first (pixviz map)",
                              path=scene.root)
        self.num_observations = sum(len(im.uv_N2) for im in self.images)
        _logger.info("training set: %d images, %d observations", len(self.images), self.num_observations)

    def __len__(self) -> int:
        return len(self.images)

    def normalization(self) -> tuple[np.ndarray, float]:
        """``(mean_3, scale)`` of the observed 3D points (central 98% per axis for the scale)."""
        xyz = np.concatenate([im.xyz_N3 for im in self.images])
        mean = xyz.mean(0)
        lo, hi = np.percentile(xyz, 1, axis=0), np.percentile(xyz, 99, axis=0)
        core = xyz[((xyz >= lo) & (xyz <= hi)).all(1)]
        core = core if len(core) else xyz
        scale = float(np.sqrt(((core - mean) ** 2).sum(1).mean()))
        return mean, max(scale, 1e-6)

    def median_depth(self) -> float:
        """Median camera-frame depth of the observed points (for L_rep's near-plane)."""
        d = np.concatenate([im.xyz_N3 @ im.pose_44[:3, :3].T[:, 2] + im.pose_44[2, 3] for im in self.images])
        return float(np.median(d))


def augment_affine(W: int, H: int, scale: float, angle_rad: float) -> np.ndarray:
    """The 3x3 affine ``p' = s Rot(theta) (p - c) + c`` about the image centre, COLMAP pixel convention."""
    c = np.array([W / 2.0, H / 2.0])
    cs, sn = math.cos(angle_rad), math.sin(angle_rad)
    L = scale * np.array([[cs, -sn], [sn, cs]])
    A = np.eye(3)
    A[:2, :2], A[:2, 2] = L, c - L @ c
    return A


def rotation_z(angle_rad: float) -> np.ndarray:
    cs, sn = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[cs, -sn, 0.0], [sn, cs, 0.0], [0.0, 0.0, 1.0]])


def warp_image(rgb: np.ndarray, A_33: np.ndarray) -> np.ndarray:
    """Warp with a COLMAP-convention affine (``cv2.warpAffine`` works on pixel indices: centres at 0)."""
    H, W = rgb.shape[:2]
    L, b = A_33[:2, :2], A_33[:2, 2]
    M = np.concatenate([L, (L @ [0.5, 0.5] + b - 0.5)[:, None]], axis=1)
    return cv2.warpAffine(rgb, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def color_jitter(rgb_f32: np.ndarray, rng: np.random.Generator, aug: AugmentConfig) -> np.ndarray:
    """Brightness, contrast, saturation and a small hue rotation, on float RGB in [0, 1]."""
    x = rgb_f32
    if aug.brightness:
        x = x * rng.uniform(1 - aug.brightness, 1 + aug.brightness)
    gray = x @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    if aug.contrast:
        c = rng.uniform(1 - aug.contrast, 1 + aug.contrast)
        x = (x - gray.mean()) * c + gray.mean()
        gray = (gray - gray.mean()) * c + gray.mean()
    if aug.saturation:
        s = rng.uniform(1 - aug.saturation, 1 + aug.saturation)
        x = gray[..., None] + (x - gray[..., None]) * s
    if aug.hue:
        a = 2 * math.pi * rng.uniform(-aug.hue, aug.hue)
        k = np.ones(3) / math.sqrt(3)
        Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        Rh = np.eye(3) + math.sin(a) * Kx + (1 - math.cos(a)) * Kx @ Kx
        x = x @ Rh.T.astype(np.float32)
    return np.clip(x, 0.0, 1.0).astype(np.float32, copy=False)


def make_sample(im: TrainImage, rng: np.random.Generator, aug: AugmentConfig | None, *,
                max_keypoints: int = 0) -> Sample:
    """An augmented example of ``im`` (``aug`` None or disabled: the image as is)."""
    H, W = im.rgb_hw3.shape[:2]
    uv, uv_rep, xyz, K, pose = im.uv_N2, im.uv_rep_N2, im.xyz_N3, im.K_33, im.pose_44
    A = np.eye(3)
    if aug is not None and aug.enabled:
        s = math.exp(rng.uniform(math.log(aug.scale_min), math.log(aug.scale_max)))
        theta = math.radians(rng.uniform(-aug.rotation_deg, aug.rotation_deg))
        A = augment_affine(W, H, s, theta)
        Rz = rotation_z(theta)
        rgb = warp_image(im.rgb_hw3, A)
        uv = uv @ A[:2, :2].T + A[:2, 2]
        uv_rep = uv_rep @ A[:2, :2].T + A[:2, 2]
        K = A @ K @ Rz.T
        T = np.eye(4)
        T[:3, :3] = Rz
        pose = T @ pose
        rgb_f = color_jitter(rgb.astype(np.float32) / 255.0, rng, aug)
    else:
        rgb_f = im.rgb_hw3.astype(np.float32) / 255.0
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    idx = np.flatnonzero(inside)
    if max_keypoints and len(idx) > max_keypoints:
        idx = np.sort(rng.choice(idx, max_keypoints, replace=False))
    return Sample(rgb_f, uv[idx], uv_rep[idx], xyz[idx], K, pose, A)


def collate(samples: list[Sample], stride: int) -> Batch:
    """Stack samples, padding images (bottom/right, to a multiple of ``stride``) and keypoints.

    Geometry becomes float32 in the scene frame (fine for SfM models near their origin, as they are).
    """
    B = len(samples)
    H = max(s.rgb_hw3.shape[0] for s in samples)
    W = max(s.rgb_hw3.shape[1] for s in samples)
    H, W = -(-H // stride) * stride, -(-W // stride) * stride
    K = max(1, max(len(s.uv_N2) for s in samples))
    image = np.zeros((B, H, W, 3), np.float32)
    uv = np.zeros((B, K, 2), np.float32)
    uv_rep = np.zeros((B, K, 2), np.float32)
    xyz = np.zeros((B, K, 3), np.float32)
    mask = np.zeros((B, K), bool)
    for b, s in enumerate(samples):
        h, w = s.rgb_hw3.shape[:2]
        n = len(s.uv_N2)
        image[b, :h, :w] = s.rgb_hw3
        uv[b, :n], uv_rep[b, :n], xyz[b, :n], mask[b, :n] = s.uv_N2, s.uv_rep_N2, s.xyz_N3, True
    return Batch(torch.from_numpy(image).permute(0, 3, 1, 2).contiguous(), torch.from_numpy(uv),
                 torch.from_numpy(uv_rep), torch.from_numpy(xyz), torch.from_numpy(mask),
                 torch.from_numpy(np.stack([s.K_33 for s in samples]).astype(np.float32)),
                 torch.from_numpy(np.stack([s.pose_44 for s in samples]).astype(np.float32)))
