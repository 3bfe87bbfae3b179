"""Augmentation on hand-made data: the warp moves image content exactly as it moves the keypoints, and the
transformed camera projects the 3D targets onto the moved keypoints."""

import math

import cv2
import numpy as np
import pytest
import torch

from pixviz.core.losses import project_points
from pixviz.data.geometry import Pose
from pixviz.train.dataset import (
    AugmentConfig,
    TrainImage,
    augment_affine,
    collate,
    color_jitter,
    make_sample,
    warp_image,
)


def _bilinear(img, uv):
    """Sample img at COLMAP-convention pixel coordinates."""
    mx = (uv[:, 0] - 0.5).astype(np.float32).reshape(1, -1)
    my = (uv[:, 1] - 0.5).astype(np.float32).reshape(1, -1)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR)[0]


def _smooth_image(H, W):
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    r = 127 + 100 * np.sin(xx / 9.0) * np.cos(yy / 13.0)
    g = 127 + 100 * np.cos(xx / 17.0 + yy / 11.0)
    b = 127 + 100 * np.sin((xx - yy) / 15.0)
    return np.stack([r, g, b], -1).astype(np.float32)


@pytest.mark.parametrize("scale,deg", [(1.0, 0.0), (0.7, 25.0), (1.4, -30.0), (1.0, 90.0)])
def test_warp_moves_content_like_keypoints(scale, deg):
    H, W = 96, 128
    img = _smooth_image(H, W)
    A = augment_affine(W, H, scale, math.radians(deg))
    warped = warp_image(img, A)
    rng = np.random.default_rng(0)
    uv = rng.uniform([20, 20], [W - 20, H - 20], size=(50, 2))
    uv_new = uv @ A[:2, :2].T + A[:2, 2]
    inside = ((uv_new > 2) & (uv_new < [W - 2, H - 2])).all(1)
    assert inside.sum() > 10
    a = _bilinear(img, uv[inside])
    b = _bilinear(warped, uv_new[inside])
    assert np.abs(a - b).max() < 2.0  # interpolating twice on a smooth image


def test_camera_transform_is_consistent():
    H, W = 96, 128
    K = np.array([[110.0, 0, 60.0], [0, 100.0, 50.0], [0, 0, 1]])  # fx != fy, off-centre principal point
    pose = Pose.look_at(np.array([0.0, -5.0, 1.0]), np.array([0.0, 0.0, 0.5]))
    rng = np.random.default_rng(1)
    X = rng.normal(size=(200, 3)) * [1.0, 0.3, 0.5] + [0, 0, 0.5]
    Xc = pose.transform(X)
    uv = Xc[:, :2] / Xc[:, 2:] @ K[:2, :2].T + K[:2, 2]
    keep = ((uv > 0) & (uv < [W, H])).all(1)
    im = TrainImage("x", np.zeros((H, W, 3), np.uint8), uv[keep], uv[keep], X[keep], K, pose.matrix)
    aug = AugmentConfig()
    for seed in range(10):
        s = make_sample(im, np.random.default_rng(seed), aug)
        assert s.rgb_hw3.dtype == np.float32 and s.rgb_hw3.shape == (H, W, 3)
        proj, depth = project_points(torch.from_numpy(s.xyz_N3)[None], torch.from_numpy(s.K_33)[None],
                                     torch.from_numpy(s.pose_44)[None])
        np.testing.assert_allclose(proj[0].numpy(), s.uv_N2, atol=1e-6)
        assert (depth > 0).all()
        R = s.pose_44[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert s.K_33[2].tolist() == [0, 0, 1]
    # no augmentation: the sample is the image as stored
    s = make_sample(im, np.random.default_rng(0), AugmentConfig(enabled=False))
    np.testing.assert_array_equal(s.uv_N2, im.uv_N2)
    np.testing.assert_array_equal(s.K_33, K)


def test_color_jitter_stays_in_range_and_changes_colours():
    img = _smooth_image(32, 32) / 255.0
    out = color_jitter(img.astype(np.float32), np.random.default_rng(0), AugmentConfig())
    assert out.dtype == np.float32 and out.min() >= 0 and out.max() <= 1
    assert np.abs(out - img).mean() > 1e-3


def test_collate_pads_images_and_keypoints():
    from pixviz.train.dataset import Sample

    a = Sample(np.ones((16, 24, 3), np.float32), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 3)), np.eye(3),
               np.eye(4))
    b = Sample(np.ones((20, 16, 3), np.float32), np.ones((5, 2)), np.ones((5, 2)), np.ones((5, 3)), np.eye(3),
               np.eye(4))
    batch = collate([a, b], 8)
    assert batch.image_B3HW.shape == (2, 3, 24, 24)
    assert batch.uv_BK2.shape == (2, 5, 2) and batch.mask_BK.sum(1).tolist() == [3, 5]
    assert batch.image_B3HW[0, :, 16:].abs().sum() == 0 and batch.image_B3HW[1, :, :, 16:].abs().sum() == 0
