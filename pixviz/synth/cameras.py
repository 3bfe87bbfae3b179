"""Camera intrinsics and walking paths.

A sequence is a person walking across the square with a phone at eye height, filming the buildings: the walk turns
smoothly and avoids lawns and trunks, the view sweeps slowly along the facades, with a little pitch, roll and bob.
Train and test sequences are separate walks (Cambridge Landmarks style), so test poses are never train poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from pixviz.data.geometry import Pose
from pixviz.synth.config import SynthConfig
from pixviz.synth.world import BUILDINGS, LAWNS, TREES, WALK_BOX


def make_camera(conf: SynthConfig) -> pycolmap.Camera:
    """A phone-like camera: ``hfov_deg`` horizontally, principal point at the centre; SIMPLE_RADIAL with k1 =
    ``distortion`` when that is non-zero, PINHOLE otherwise."""
    W, H = conf.width, conf.height
    f = 0.5 * W / np.tan(np.radians(conf.hfov_deg) / 2)
    if conf.distortion:
        return pycolmap.Camera(model="SIMPLE_RADIAL", width=W, height=H, params=[f, W / 2, H / 2, conf.distortion])
    return pycolmap.Camera(model="PINHOLE", width=W, height=H, params=[f, f, W / 2, H / 2])


@dataclass(frozen=True)
class Sequence:
    name: str  # "seq3"
    split: str  # "train" or "test"
    poses: list[Pose]

    def image_names(self) -> list[str]:
        return [f"{self.name}/frame{i:05d}.png" for i in range(len(self.poses))]


def _free(p: np.ndarray, margin: float = 1.0) -> bool:
    x, y = p
    x0, x1, y0, y1 = WALK_BOX
    if not (x0 < x < x1 and y0 < y < y1):
        return False
    for lx0, lx1, ly0, ly1 in LAWNS:
        if lx0 - margin < x < lx1 + margin and ly0 - margin < y < ly1 + margin:
            return False
    return all(np.hypot(x - tx, y - ty) > r * 0.6 + margin for tx, ty, r, _ in TREES)


def _facade_distance(p: np.ndarray, yaw: float) -> float:
    """Distance from ``p`` along the ground direction ``yaw`` to the first building (60 m if none)."""
    d = np.array([np.cos(yaw), np.sin(yaw)])
    best = 60.0
    for b in BUILDINGS:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (np.array([b.x0, b.y0]) - p) / d
            t2 = (np.array([b.x1, b.y1]) - p) / d
        tmin, tmax = np.nanmax(np.minimum(t1, t2)), np.nanmin(np.maximum(t1, t2))
        if tmax >= max(tmin, 0):
            best = min(best, max(tmin, 0.0))
    return best


def _smooth_noise(rng: np.random.Generator, n: int, sigma: float, corr: float = 0.85) -> np.ndarray:
    """An AR(1) sequence with stationary std ``sigma``."""
    out = np.empty(n)
    x = rng.normal(0, sigma)
    for i in range(n):
        x = corr * x + np.sqrt(1 - corr**2) * rng.normal(0, sigma)
        out[i] = x
    return out


def _start(rng: np.random.Generator, yaw: float, near: np.ndarray | None = None) -> np.ndarray:
    """A free spot from which the view ``yaw`` meets a building 12-40 m away (near ``near`` when given)."""
    for _ in range(2000):
        if near is None:
            p = rng.uniform([WALK_BOX[0], WALK_BOX[2]], [WALK_BOX[1], WALK_BOX[3]])
        else:
            a, r = rng.uniform(0, 2 * np.pi), rng.uniform(1.5, 4.0)
            p = near + r * np.array([np.cos(a), np.sin(a)])
        if _free(p, 1.5) and 12.0 <= _facade_distance(p, yaw) <= 40.0:
            return p
    return p if _free(p, 1.0) else np.zeros(2)


def _camera_pose(p: np.ndarray, yaw: float, height: float, target_h: float, pitch_noise: float, roll: float,
                 bob: float) -> Pose:
    """The phone at ground position ``p`` looking along ``yaw``, tilted up towards ``target_h`` on the facade."""
    dist = _facade_distance(p, yaw)
    pitch = np.clip(np.arctan2(target_h - height, dist), np.radians(-2), np.radians(12)) + pitch_noise
    eye = np.array([p[0], p[1], height + bob])
    fwd = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    base = Pose.look_at(eye, eye + fwd)
    c, s = np.cos(roll), np.sin(roll)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return Pose.from_center(Rz @ base.R, eye)


def _gait(rng: np.random.Generator, n: int, eye_height: float) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """A walker's own sway: pitch and roll noise, the height looked at, eye height, and the phase of the bob."""
    pitch_noise = _smooth_noise(rng, n, np.radians(1.5))
    roll = _smooth_noise(rng, n, np.radians(1.5))
    return pitch_noise, roll, rng.uniform(2.5, 5.0), eye_height + rng.normal(0, 0.04), rng.uniform(0, 2 * np.pi)


def walk(rng: np.random.Generator, n: int, step: float, eye_height: float, start: np.ndarray,
         yaw_centre: float) -> list[Pose]:
    """One walking sequence of ``n`` poses from ``start``; the view sweeps steadily through ``yaw_centre``."""
    p = np.asarray(start, np.float64)
    heading = rng.uniform(0, 2 * np.pi)
    rate = rng.choice([-1, 1]) * rng.uniform(0.015, 0.05) * step
    yaw = yaw_centre - rate * (n - 1) / 2
    yaw_noise = _smooth_noise(rng, n, 0.1)
    pitch_noise, roll, target_h, height, phase = _gait(rng, n, eye_height)
    poses = []
    for k in range(n):
        if k:
            heading += rng.normal(0, 0.12)
            for turn in [0.0] + [s * a for a in np.arange(0.3, np.pi + 0.01, 0.3) for s in (1, -1)]:
                q = p + step * np.array([np.cos(heading + turn), np.sin(heading + turn)])
                if _free(q):
                    heading += turn
                    p = q
                    break
            yaw += rate
            if _facade_distance(p, yaw) > 45.0:  # the view swept into a gap between buildings: sweep back
                rate = -rate
                yaw += 2 * rate
        poses.append(_camera_pose(p, yaw + yaw_noise[k], height, target_h, pitch_noise[k], roll[k],
                                  0.025 * np.sin(phase + k * step / 0.7 * np.pi)))
    return poses


def _yaw(pose: Pose) -> float:
    return float(np.arctan2(pose.R[2, 1], pose.R[2, 0]))


def follow(rng: np.random.Generator, ref: list[Pose], n: int, step: float, eye_height: float,
           offset: float) -> list[Pose]:
    """Another walk along a stretch of the walk ``ref`` (Cambridge Landmarks style: the same street on another
    day): ``n`` poses from a random stretch of it, at a random fraction of a step, up to ``offset`` metres to the
    side (a smooth drift), looking about the same way (+-10 deg drift) with its own pitch, roll and bob."""
    centres = np.array([q.center[:2] for q in ref])
    yaws = np.unwrap([_yaw(q) for q in ref])
    start = rng.integers(0, max(1, len(ref) - n)) + rng.uniform(0, 1)
    along = np.clip(start + np.arange(n) * rng.uniform(0.8, 1.2), 0, len(ref) - 1)
    side = rng.choice([-1, 1]) * rng.uniform(0.3, 0.7) * offset + _smooth_noise(rng, n, 0.3 * offset, 0.9)
    yaw_noise = _smooth_noise(rng, n, np.radians(10), 0.9)
    pitch_noise, roll, target_h, height, phase = _gait(rng, n, eye_height)
    poses = []
    for k, a in enumerate(along):
        i = min(int(a), len(ref) - 2)
        c = centres[i] + (a - i) * (centres[i + 1] - centres[i])
        tangent = centres[i + 1] - centres[i]
        normal = np.array([-tangent[1], tangent[0]]) / max(np.linalg.norm(tangent), 1e-9)
        for shrink in (1.0, 0.5, 0.0):  # keep off lawns and trunks: come back towards the reference path
            p = c + shrink * np.clip(side[k], -offset, offset) * normal
            if _free(p, 0.5):
                break
        yaw = yaws[i] + (a - i) * (yaws[i + 1] - yaws[i]) + yaw_noise[k]
        poses.append(_camera_pose(p, yaw, height, target_h, pitch_noise[k], roll[k],
                                  0.025 * np.sin(phase + k * step / 0.7 * np.pi)))
    return poses


def sequences(conf: SynthConfig) -> list[Sequence]:
    """Train sequences ``seq1..seqK``, then test sequences ``seqK+1..``.

    The train walks look all around the square (sequence k centred near the view direction 2 pi k / K, the
    whole pattern turned a little per seed). Test walk j re-walks a stretch of train walk j mod K a little to the
    side (``test_walks="follow"``), or starts a few metres from its middle and goes its own way (``"free"``): the
    test views are near train views without repeating them.
    """
    out = []
    K = conf.n_train_seqs
    phase = np.random.default_rng([conf.seed, 3, 0]).uniform(-0.3, 0.3)
    for k in range(K):
        rng = np.random.default_rng([conf.seed, 3, k + 1])
        yaw = phase + 2 * np.pi * (k + rng.uniform(-0.2, 0.2)) / K
        poses = walk(rng, conf.train_per_seq, conf.step, conf.eye_height, _start(rng, yaw), yaw)
        out.append(Sequence(f"seq{k + 1}", "train", poses))
    for j in range(conf.n_test_seqs):
        rng = np.random.default_rng([conf.seed, 3, K + j + 1])
        ref_walk = out[j % K].poses
        if conf.test_walks == "follow":
            poses = follow(rng, ref_walk, conf.test_per_seq, conf.step, conf.eye_height, conf.test_offset)
        else:
            ref = ref_walk[len(ref_walk) // 2]
            yaw = _yaw(ref) + rng.uniform(-0.25, 0.25)
            poses = walk(rng, conf.test_per_seq, conf.step, conf.eye_height, _start(rng, yaw, ref.center[:2]), yaw)
        out.append(Sequence(f"seq{K + j + 1}", "test", poses))
    return out
