"""Each loss on hand-built inputs with known values, NaN-safety, and gradients (gradcheck in double)."""

import math

import pytest
import torch

from pixviz.core.losses import (
    coord_loss,
    keypoint_heatmap,
    peak_loss,
    project_points,
    reprojection_loss,
    sample_at,
    sim_loss,
)


def test_coord_loss_known_value_and_mask():
    gt = torch.zeros(1, 3, 3)
    pred = gt.clone()
    pred[0, 0] = torch.tensor([3.0, 4.0, 0.0])  # distance 5
    pred[0, 1] = torch.tensor([0.0, 0.0, 1.0])  # distance 1
    pred[0, 2] = torch.tensor([100.0, 0.0, 0.0])  # masked out
    mask = torch.tensor([[True, True, False]])
    assert coord_loss(pred, gt, mask).item() == pytest.approx(3.0, abs=1e-5)


def _camera():
    K = torch.tensor([[[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]]])
    pose = torch.eye(4)[None]
    return K, pose


def test_reprojection_loss_known_value():
    K, pose = _camera()
    X = torch.tensor([[[0.1, 0.2, 1.0], [0.0, 0.0, 2.0]]])
    uv, depth = project_points(X, K, pose)
    torch.testing.assert_close(uv, torch.tensor([[[60.0, 60.0], [50.0, 40.0]]]))
    target = uv + torch.tensor([[[3.0, 4.0], [0.0, -2.0]]])  # errors 5 and 2 px
    mask = torch.ones(1, 2, dtype=torch.bool)
    assert reprojection_loss(X, target, K, pose, mask).item() == pytest.approx(3.5, abs=1e-4)
    # DSAC*'s soft clamp: an error e above c counts sqrt(c * e): 5 px with c = 1.25 -> 2.5
    soft = reprojection_loss(X, target, K, pose, mask, soft_clamp=1.25).item()
    assert soft == pytest.approx((2.5 + math.sqrt(2.0 * 1.25)) / 2, abs=1e-4)
    # beyond max_reproj the term switches to the 3D distance to the target
    far = reprojection_loss(X, target, K, pose, mask, gt_xyz_BK3=X + torch.tensor([0.0, 0.0, 0.25]), max_reproj=3.0)
    assert far.item() == pytest.approx((0.25 + 2.0) / 2, abs=1e-4)
    # a translated camera: x_cam = X + t
    pose2 = pose.clone()
    pose2[0, :3, 3] = torch.tensor([0.0, 0.0, 1.0])  # depth 2 and 3
    uv2, _ = project_points(X, K, pose2)
    torch.testing.assert_close(uv2[0, 0], torch.tensor([50 + 100 * 0.1 / 2, 40 + 100 * 0.2 / 2]))


def test_reprojection_loss_behind_camera_falls_back_to_3d_distance():
    K, pose = _camera()
    gt = torch.tensor([[[0.0, 0.0, 1.0]]])
    target, _ = project_points(gt, K, pose)
    pred = torch.tensor([[[0.0, 0.0, -1.0]]], requires_grad=True)  # behind: 3D distance 2
    mask = torch.ones(1, 1, dtype=torch.bool)
    loss = reprojection_loss(pred, target, K, pose, mask, gt_xyz_BK3=gt, min_depth=0.1)
    assert loss.item() == pytest.approx(2.0, abs=1e-5)
    loss.backward()
    assert torch.isfinite(pred.grad).all() and pred.grad[0, 0, 2] < 0  # pulled towards the front
    # without a 3D target: the depth is clamped, still finite
    pred2 = torch.tensor([[[0.5, 0.0, 0.0]]], requires_grad=True)  # on the camera plane
    loss2 = reprojection_loss(pred2, target, K, pose, mask, min_depth=0.1, max_reproj=1000.0)
    loss2.backward()
    assert math.isfinite(loss2.item()) and loss2.item() == pytest.approx(500.0, abs=1e-3)
    assert torch.isfinite(pred2.grad).all()


def test_sim_loss_known_values():
    ref = torch.tensor([[[[1.0, 1.0], [0.0, 0.0]]]])
    assert sim_loss(ref.clone(), ref, patch=2).item() == pytest.approx(0.0, abs=1e-6)
    assert sim_loss(3 * ref, ref, patch=2).item() == pytest.approx(0.0, abs=1e-6)  # scale-invariant per patch
    pred = torch.tensor([[[[1.0, 0.0], [0.0, 0.0]]]])
    assert sim_loss(pred, ref, patch=2).item() == pytest.approx(1 - 1 / math.sqrt(2), abs=1e-6)
    assert sim_loss(1 - ref, ref, patch=2).item() == pytest.approx(1.0, abs=1e-6)
    # two patches of 2x2 on a 2x4 map: one perfect, one empty with prediction mean 0.25
    ref2 = torch.tensor([[[[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]]])
    pred2 = torch.tensor([[[[1.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0]]]])
    assert sim_loss(pred2, ref2, patch=2, empty="zero").item() == pytest.approx(1 - (1 + 0.75) / 2, abs=1e-6)
    assert sim_loss(pred2, ref2, patch=2, empty="ignore").item() == pytest.approx(0.0, abs=1e-6)
    # partial border patches: a 3x3 map with patch 2 has 4 patches
    ref3 = torch.zeros(1, 1, 3, 3)
    ref3[0, 0, 2, 2] = 1
    assert sim_loss(ref3.clone(), ref3, patch=2, empty="ignore").item() == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("empty", ["zero", "ignore"])
def test_sim_loss_all_zero_patches_no_nan(empty):
    ref = torch.zeros(2, 1, 8, 8)
    for pred in (torch.zeros(2, 1, 8, 8, requires_grad=True), torch.rand(2, 1, 8, 8, requires_grad=True)):
        loss = sim_loss(pred, ref, patch=4, empty=empty)
        loss.backward()
        assert torch.isfinite(loss) and torch.isfinite(pred.grad).all()
    # reference with keypoints but an all-zero prediction
    ref[0, 0, 1, 1] = 1
    pred = torch.zeros(2, 1, 8, 8, requires_grad=True)
    loss = sim_loss(pred, ref, patch=4, empty=empty)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(pred.grad).all()


def test_peak_loss_known_values():
    ref = torch.tensor([[[[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]]])  # patch 1 has a keypoint, patch 2 not
    pred = torch.tensor([[[[1.0, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0]]]])
    assert peak_loss(pred, ref, patch=2).item() == pytest.approx(1 - (1 - 0.25), abs=1e-6)  # patch 2 ignored
    assert peak_loss(torch.full_like(pred, 0.5), ref, patch=2).item() == pytest.approx(1.0)
    empty = peak_loss(pred.requires_grad_(True), torch.zeros_like(ref), patch=2)
    empty.backward()
    assert empty.item() == 1.0 and torch.isfinite(pred.grad).all()


def test_keypoint_heatmap_cells():
    uv = torch.tensor([[[4.0, 4.0], [15.9, 0.1], [100.0, 100.0], [9.0, 17.0]]])  # 3rd outside, 4th masked
    mask = torch.tensor([[True, True, True, False]])
    ref = keypoint_heatmap(uv, mask, 3, 2, 8)
    expected = torch.zeros(1, 1, 3, 2)
    expected[0, 0, 0, 0] = 1
    expected[0, 0, 0, 1] = 1
    torch.testing.assert_close(ref, expected)


# --- gradients ---------------------------------------------------------------------------------------------------
def test_gradcheck_coord_loss():
    torch.manual_seed(0)
    pred = torch.randn(2, 5, 3, dtype=torch.float64, requires_grad=True)
    gt = torch.randn(2, 5, 3, dtype=torch.float64)
    mask = torch.rand(2, 5) > 0.3
    assert torch.autograd.gradcheck(lambda p: coord_loss(p, gt, mask), (pred,))


def test_gradcheck_reprojection_loss():
    torch.manual_seed(0)
    K = torch.tensor([[[100.0, 0.0, 50.0], [0.0, 90.0, 40.0], [0.0, 0.0, 1.0]]], dtype=torch.float64).repeat(2, 1, 1)
    pose = torch.eye(4, dtype=torch.float64)[None].repeat(2, 1, 1)
    pose[1, :3, 3] = torch.tensor([0.1, -0.2, 0.5], dtype=torch.float64)
    gt = torch.randn(2, 6, 3, dtype=torch.float64) * 0.3 + torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64)
    uv, _ = project_points(gt, K, pose)
    uv = uv + torch.randn_like(uv)
    pred = (gt + 0.05 * torch.randn_like(gt)).requires_grad_(True)
    with torch.no_grad():
        pred[0, 0, 2] = -1.0  # one behind the camera: the 3D-distance branch
    mask = torch.ones(2, 6, dtype=torch.bool)
    mask[1, 5] = False
    for soft in (None, 0.5):
        def f(p, soft=soft):
            return reprojection_loss(p, uv, K, pose, mask, gt_xyz_BK3=gt, min_depth=0.1, soft_clamp=soft)

        assert torch.autograd.gradcheck(f, (pred,))


def test_gradcheck_sim_loss():
    torch.manual_seed(0)
    pred = (0.1 + 0.8 * torch.rand(1, 1, 6, 6, dtype=torch.float64)).requires_grad_(True)
    ref = (torch.rand(1, 1, 6, 6) > 0.7).double()
    ref[..., :3, :3] = 0  # one all-zero patch
    for empty in ("zero", "ignore"):
        assert torch.autograd.gradcheck(lambda p, empty=empty: sim_loss(p, ref, patch=3, empty=empty), (pred,))


def test_gradcheck_peak_loss():
    torch.manual_seed(0)
    pred = (0.1 + 0.8 * torch.rand(1, 1, 6, 6, dtype=torch.float64)).requires_grad_(True)
    ref = (torch.rand(1, 1, 6, 6) > 0.7).double()
    assert torch.autograd.gradcheck(lambda p: peak_loss(p, ref, patch=3), (pred,))


def test_gradcheck_sample_at():
    torch.manual_seed(0)
    m = torch.randn(1, 3, 4, 5, dtype=torch.float64, requires_grad=True)
    uv = torch.tensor([[[5.3, 7.1], [20.2, 3.3], [13.7, 25.9]]], dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x: sample_at(x, uv, 8), (m,))
