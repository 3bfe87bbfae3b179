"""Poses, rotations, projection, pose errors and similarity alignment.

Conventions (SPEC.md): a pose is world-to-camera, ``x_cam = R @ X_world + t``, OpenCV camera axes; quaternions
are ``qw qx qy qz``; the camera centre is ``C = -R.T @ t``; pixel centres are at +0.5 (COLMAP). Cameras are
``pycolmap.Camera`` objects, whose models (PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, ...) do the
projection and distortion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

# COLMAP models whose distortion is OpenCV's (k1, k2, p1, p2[, k3...]): index of each OpenCV coefficient in params.
_OPENCV_DIST = {
    "SIMPLE_PINHOLE": {},
    "PINHOLE": {},
    "SIMPLE_RADIAL": {0: 3},
    "RADIAL": {0: 3, 1: 4},
    "OPENCV": {0: 4, 1: 5, 2: 6, 3: 7},
    "FULL_OPENCV": {0: 4, 1: 5, 2: 6, 3: 7, 4: 8, 5: 9, 6: 10, 7: 11},
}


def quat_to_rotmat(qvec_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(qw, qx, qy, qz)`` to a 3x3 rotation matrix (normalizes the input)."""
    q = np.asarray(qvec_wxyz, dtype=np.float64)
    n = np.linalg.norm(q)
    if q.shape != (4,) or not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"not a quaternion: {qvec_wxyz!r}")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotmat_to_quat(R_33: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix to a unit quaternion ``(qw, qx, qy, qz)`` with ``qw >= 0``."""
    xyzw = pycolmap.Rotation3d(np.asarray(R_33, dtype=np.float64)).quat
    q = np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]])
    return -q if q[0] < 0 else q


@dataclass(frozen=True)
class Pose:
    """A world-to-camera rigid transform ``x_cam = R @ X_world + t``."""

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=np.float64).reshape(3))

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_qt(cls, qvec_wxyz: np.ndarray, tvec: np.ndarray) -> Pose:
        return cls(quat_to_rotmat(qvec_wxyz), tvec)

    @classmethod
    def from_center(cls, R: np.ndarray, center: np.ndarray) -> Pose:
        """From the world-to-camera rotation and the camera centre in world coordinates."""
        R = np.asarray(R, dtype=np.float64)
        return cls(R, -R @ np.asarray(center, dtype=np.float64))

    @classmethod
    def from_matrix(cls, T_44: np.ndarray) -> Pose:
        T = np.asarray(T_44, dtype=np.float64)
        return cls(T[:3, :3], T[:3, 3])

    @classmethod
    def from_rigid3d(cls, rigid: pycolmap.Rigid3d) -> Pose:
        return cls(rigid.rotation.matrix(), rigid.translation)

    @classmethod
    def look_at(cls, eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> Pose:
        """A camera at ``eye`` looking at ``target``; image ``y`` points away from ``up`` (OpenCV axes)."""
        eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
        z = target - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("look_at: viewing direction is parallel to up")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        return cls.from_center(np.stack([x, y, z]), eye)

    @property
    def qvec(self) -> np.ndarray:
        """``(qw, qx, qy, qz)`` with ``qw >= 0``."""
        return rotmat_to_quat(self.R)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, ``-R.T @ t``."""
        return -self.R.T @ self.t

    @property
    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T

    def inverse(self) -> Pose:
        return Pose(self.R.T, -self.R.T @ self.t)

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: ``(a @ b)(X) == a(b(X))``."""
        return Pose(self.R @ other.R, self.R @ other.t + self.t)

    def transform(self, X_N3: np.ndarray) -> np.ndarray:
        """Apply to points (N, 3): world to camera for a world-to-camera pose."""
        return np.asarray(X_N3, dtype=np.float64) @ self.R.T + self.t

    def to_rigid3d(self) -> pycolmap.Rigid3d:
        return pycolmap.Rigid3d(pycolmap.Rotation3d(self.R), self.t)

    def is_finite(self) -> bool:
        return bool(np.isfinite(self.R).all() and np.isfinite(self.t).all())


def project(camera: pycolmap.Camera, pose: Pose, X_N3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points into an image with the camera's model (distortion included).

    Returns:
        ``(uv_N2, depth_N)``: pixel coordinates (COLMAP convention) and z-depth; points behind the camera
        get NaN pixel coordinates.
    """
    X_cam = pose.transform(X_N3)
    depth_N = X_cam[:, 2].copy()
    if len(X_cam) == 0:
        return np.zeros((0, 2)), depth_N
    uv_N2 = np.asarray(camera.img_from_cam(np.ascontiguousarray(X_cam)), dtype=np.float64)
    uv_N2[depth_N <= 0] = np.nan
    return uv_N2, depth_N


def unproject(camera: pycolmap.Camera, pose: Pose, uv_N2: np.ndarray, depth_N: np.ndarray) -> np.ndarray:
    """Pixels with z-depth back to world points (distortion undone by the camera model)."""
    xy_N2 = np.asarray(camera.cam_from_img(np.ascontiguousarray(uv_N2, dtype=np.float64)))
    X_cam = np.concatenate([xy_N2, np.ones((len(xy_N2), 1))], axis=1) * np.asarray(depth_N)[:, None]
    return pose.inverse().transform(X_cam)


def triangulate_dlt(P_NK34: np.ndarray, ray_NK2: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of N points, each from K views: their world-to-camera ``[R | t]`` and the
    normalized image coordinates of the point in each (``cam_from_img``). NaN where the solution is at infinity."""
    P, x = np.asarray(P_NK34, np.float64), np.asarray(ray_NK2, np.float64)
    A = np.concatenate([x[..., :1] * P[:, :, 2] - P[:, :, 0], x[..., 1:] * P[:, :, 2] - P[:, :, 1]], axis=1)
    X = np.linalg.svd(A)[2][:, -1]
    w = X[:, 3:]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.abs(w) > 1e-12, X[:, :3] / w, np.nan)


def calibration_matrix(camera: pycolmap.Camera) -> np.ndarray:
    """The 3x3 K of a perspective COLMAP camera (pixel centres at +0.5)."""
    return np.asarray(camera.calibration_matrix(), dtype=np.float64)


def frustum_segments(camera, pose: Pose, depth: float) -> np.ndarray:
    """Line segments (8, 2, 3) of a camera's frustum of the given depth, in world coordinates."""
    K = calibration_matrix(camera)
    w, h = camera.width, camera.height
    corners = np.array([[0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1]], dtype=np.float64)
    rays = corners @ np.linalg.inv(K).T
    rays *= depth / rays[:, 2:3]
    world = (rays - pose.t) @ pose.R  # R.T @ (x - t)
    c = pose.center
    segs = [(c, world[k]) for k in range(4)] + [(world[k], world[(k + 1) % 4]) for k in range(4)]
    return np.array(segs, dtype=np.float32)


def opencv_dist_coeffs(camera: pycolmap.Camera) -> np.ndarray:
    """OpenCV distortion coefficients (k1, k2, p1, p2[, k3, k4, k5, k6]) of a COLMAP camera.

    Raises:
        ValueError: for models whose distortion OpenCV's pinhole model cannot express (fisheye, ...).
    """
    name = camera.model.name
    if name not in _OPENCV_DIST:
        raise ValueError(f"camera model {name} has no OpenCV equivalent")
    mapping = _OPENCV_DIST[name]
    dist = np.zeros(8 if name == "FULL_OPENCV" else 4)
    params = np.asarray(camera.params)
    for cv_idx, colmap_idx in mapping.items():
        dist[cv_idx] = params[colmap_idx]
    return dist


def pose_error(est: Pose, gt: Pose) -> tuple[float, float]:
    """``(translation error |C_est - C_gt|, rotation error in degrees)``; inf for a non-finite estimate."""
    if not est.is_finite():
        return float("inf"), float("inf")
    t_err = float(np.linalg.norm(est.center - gt.center))
    cos = (np.trace(est.R @ gt.R.T) - 1.0) / 2.0
    r_err = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return t_err, r_err


def umeyama(src_N3: np.ndarray, dst_N3: np.ndarray, *, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity ``dst ~ s * R @ src + t`` minimizing squared error (Umeyama 1991).

    Returns:
        ``(s, R_33, t_3)``.
    """
    src, dst = np.asarray(src_N3, dtype=np.float64), np.asarray(dst_N3, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError("umeyama needs two (N, 3) arrays with N >= 3")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var_s = (xs**2).sum() / len(src)
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t
