import cv2
import numpy as np
import pycolmap
import pytest

from pixviz.data.geometry import (
    Pose,
    calibration_matrix,
    opencv_dist_coeffs,
    pose_error,
    project,
    quat_to_rotmat,
    rotmat_to_quat,
    umeyama,
    unproject,
)


def random_rotation(rng):
    q = rng.normal(size=4)
    return quat_to_rotmat(q / np.linalg.norm(q))


def test_quaternion_known_values():
    # 90 degrees about z: x -> y.
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    R = quat_to_rotmat(q)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(rotmat_to_quat(R), q, atol=1e-12)
    np.testing.assert_allclose(quat_to_rotmat([1, 0, 0, 0]), np.eye(3))


def test_quaternion_round_trip_and_sign():
    rng = np.random.default_rng(0)
    for _ in range(50):
        R = random_rotation(rng)
        q = rotmat_to_quat(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(quat_to_rotmat(q), R, atol=1e-10)
        np.testing.assert_allclose(quat_to_rotmat(-q), R, atol=1e-10)  # q and -q are the same rotation
    with pytest.raises(ValueError):
        quat_to_rotmat([0, 0, 0, 0])


def test_pose_center_inverse_compose():
    rng = np.random.default_rng(1)
    a = Pose(random_rotation(rng), rng.normal(size=3))
    b = Pose(random_rotation(rng), rng.normal(size=3))
    np.testing.assert_allclose(a.transform(a.center[None])[0], 0, atol=1e-12)  # centre maps to the origin
    np.testing.assert_allclose((a @ a.inverse()).matrix, np.eye(4), atol=1e-12)
    X = rng.normal(size=(5, 3))
    np.testing.assert_allclose((a @ b).transform(X), a.transform(b.transform(X)), atol=1e-12)
    np.testing.assert_allclose(Pose.from_qt(a.qvec, a.t).matrix, a.matrix, atol=1e-12)
    np.testing.assert_allclose(Pose.from_rigid3d(a.to_rigid3d()).matrix, a.matrix, atol=1e-12)
    np.testing.assert_allclose(Pose.from_center(a.R, a.center).t, a.t, atol=1e-12)


def test_look_at_points_the_optical_axis():
    p = Pose.look_at([0, -5, 1.6], [0, 0, 1.6])
    np.testing.assert_allclose(p.R[2], [0, 1, 0], atol=1e-12)  # z forward
    np.testing.assert_allclose(p.R[1], [0, 0, -1], atol=1e-12)  # image y points down
    np.testing.assert_allclose(p.center, [0, -5, 1.6], atol=1e-12)


CAMERAS = {
    "SIMPLE_PINHOLE": [500, 320, 240],
    "PINHOLE": [500, 510, 320, 240],
    "SIMPLE_RADIAL": [500, 320, 240, -0.08],
    "RADIAL": [500, 320, 240, -0.08, 0.01],
    "OPENCV": [500, 505, 320, 240, -0.1, 0.02, 0.001, -0.002],
}


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_projection_round_trip_and_matches_opencv(model):
    cam = pycolmap.Camera(model=model, width=640, height=480, params=CAMERAS[model])
    rng = np.random.default_rng(2)
    pose = Pose(random_rotation(rng), [0.1, -0.2, 0.3])
    X_cam = np.c_[rng.uniform(-0.4, 0.4, (100, 2)), np.ones(100)] * rng.uniform(2, 10, (100, 1))
    X = pose.inverse().transform(X_cam)
    uv, depth = project(cam, pose, X)
    np.testing.assert_allclose(depth, X_cam[:, 2], atol=1e-9)
    np.testing.assert_allclose(unproject(cam, pose, uv, depth), X, atol=1e-6)
    # OpenCV with the converted K and distortion gives the same pixels (same pixel convention on both sides).
    rvec, _ = cv2.Rodrigues(pose.R)
    uv_cv, _ = cv2.projectPoints(X, rvec, pose.t, calibration_matrix(cam), opencv_dist_coeffs(cam))
    np.testing.assert_allclose(uv_cv.reshape(-1, 2), uv, atol=1e-6)


def test_projection_behind_camera_is_nan():
    cam = pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[500, 500, 320, 240])
    uv, depth = project(cam, Pose.identity(), np.array([[0, 0, -1.0], [0, 0, 2.0]]))
    assert np.isnan(uv[0]).all() and np.allclose(uv[1], [320, 240]) and depth[0] < 0


def test_dist_coeffs_of_unsupported_model():
    cam = pycolmap.Camera(model="OPENCV_FISHEYE", width=64, height=48, params=[50, 50, 32, 24, 0, 0, 0, 0])
    with pytest.raises(ValueError):
        opencv_dist_coeffs(cam)


def test_pose_error_known_values():
    gt = Pose.identity()
    R10 = quat_to_rotmat([np.cos(np.radians(5)), np.sin(np.radians(5)), 0, 0])  # 10 degrees about x
    est = Pose.from_center(R10, [0.3, 0.4, 0.0])
    t_err, r_err = pose_error(est, gt)
    assert t_err == pytest.approx(0.5) and r_err == pytest.approx(10.0)
    assert pose_error(gt, gt) == (0.0, 0.0)
    assert pose_error(Pose(np.full((3, 3), np.nan), np.zeros(3)), gt) == (float("inf"), float("inf"))


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(20, 3))
    R, s, t = random_rotation(rng), 2.5, np.array([1.0, -2.0, 0.5])
    dst = s * src @ R.T + t
    s_est, R_est, t_est = umeyama(src, dst)
    assert s_est == pytest.approx(s)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-10)
    s1, R1, _ = umeyama(src, src @ R.T, with_scale=False)
    assert s1 == 1.0 and np.allclose(R1, R)
