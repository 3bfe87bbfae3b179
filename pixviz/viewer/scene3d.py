"""The 3D scene: SfM cloud, train cameras, every test query's estimated frustum coloured by its error, and the
selected query (GT frustum with its image, estimated frustums, predicted 3D keypoints, optional rays).

Everything is built once; later changes only set properties of the existing handles (pose, colour, points).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np
import viser

from pixviz.core.result import QueryResult
from pixviz.data.geometry import Pose, calibration_matrix, frustum_segments, rotmat_to_quat
from pixviz.viewer import colors

MAX_POINTS = 300_000  # SfM points sent to the browser
MAX_RAYS = 400


def frustum_params(camera) -> tuple[float, float]:
    """Vertical field of view (radians) and aspect of a ``pycolmap.Camera``."""
    K = calibration_matrix(camera)
    return 2.0 * math.atan2(camera.height / 2.0, K[1, 1]), camera.width / camera.height


def viser_pose(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """``(wxyz, position)`` of the camera-to-world transform (Viser's frustums use the OpenCV camera frame)."""
    return rotmat_to_quat(pose.R.T), pose.center


def _up_vector(scene, names: list[str]) -> np.ndarray:
    ups = np.array([-scene.pose(n).R[1] for n in names]) if names else np.array([[0.0, 0.0, 1.0]])
    up = ups.mean(0)
    n = np.linalg.norm(up)
    return up / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])


class Scene3D:
    """The 3D view of one scene on a Viser server.

    Args:
        server: The Viser server.
        scene: The scene.
        test_names: The queries shown as clickable frustums.
        on_click_query: Called with a query's name when its frustum is clicked.
    """

    def __init__(self, server: viser.ViserServer, scene, test_names: list[str],
                 on_click_query: Callable[[str], None] | None = None) -> None:
        self.server = server
        self.scene = scene
        self.test_names = list(test_names)
        self.extent = scene.extent() or 1.0
        self.on_click_query = on_click_query
        self.current: str | None = None
        self.up = _up_vector(scene, scene.names)
        self.test_frustums: dict[str, viser.CameraFrustumHandle] = {}
        self.test_colors: dict[str, tuple[int, int, int]] = {}
        self._build()

    # --- construction -------------------------------------------------------------------------------------------
    def _build(self) -> None:
        s, scene, ext = self.server.scene, self.scene, self.extent
        s.set_up_direction(tuple(float(x) for x in self.up))
        pts = scene.points if scene.num_points3D else {"xyz": np.zeros((0, 3)), "rgb": np.zeros((0, 3), np.uint8)}
        xyz, rgb = pts["xyz"], pts["rgb"]
        if len(xyz) > MAX_POINTS:
            keep = np.random.default_rng(0).choice(len(xyz), MAX_POINTS, replace=False)
            xyz, rgb = xyz[keep], rgb[keep]
        self.points = s.add_point_cloud(
            "/sfm/points", xyz.astype(np.float32) if len(xyz) else np.zeros((1, 3), np.float32),
            rgb if len(rgb) else np.zeros((1, 3), np.uint8), point_size=ext * 0.002, point_shape="rounded",
            precision="float32", visible=bool(len(xyz)))
        # Train cameras: one line-segment node for all (hundreds of frustums cost one message).
        segs = [frustum_segments(scene.camera(n), scene.pose(n), 0.02 * ext) for n in scene.train_names]
        self.train_cams = s.add_line_segments(
            "/sfm/train_cameras", np.concatenate(segs) if segs else np.zeros((1, 2, 3), np.float32), colors.TRAIN,
            thickness=1.0, thickness_units="screen", visible=bool(segs))
        for i, name in enumerate(self.test_names):
            cam, pose = scene.camera(name), scene.pose(name)
            fov, aspect = frustum_params(cam)
            wxyz, pos = viser_pose(pose)
            h = s.add_camera_frustum(f"/test/q{i:04d}_{_node(name)}", fov, aspect, scale=0.03 * ext, thickness=2.0,
                                     thickness_units="screen", color=colors.PENDING, wxyz=wxyz, position=pos)
            h.on_click(lambda _ev, n=name: self._clicked(n))
            self.test_frustums[name] = h
            self.test_colors[name] = colors.PENDING
        first = self.test_names[0] if self.test_names else scene.names[0]
        fov, aspect = frustum_params(scene.camera(first))
        self.gt = s.add_camera_frustum("/query/gt", fov, aspect, scale=0.06 * ext, thickness=3.0,
                                       thickness_units="screen", color=colors.GT, visible=False)
        self.est = {label: s.add_camera_frustum(f"/query/est_{label}", fov, aspect, scale=0.06 * ext, thickness=3.0,
                                                thickness_units="screen", color=c, visible=False)
                    for label, c in (("A", colors.EST_A), ("B", colors.EST_B))}
        self.error_lines = s.add_line_segments("/query/error_line", np.zeros((1, 2, 3), np.float32), colors.EST_A,
                                               thickness=2.0, thickness_units="screen", visible=False)
        kp = ext * 0.006
        self._kp_colors = {("A", True): colors.INLIER, ("A", False): colors.OUTLIER,
                           ("B", True): colors.INLIER_B, ("B", False): colors.OUTLIER_B}
        self.kps = {
            ("A", True): s.add_point_cloud("/query/kps_A/inliers", np.zeros((1, 3), np.float32), colors.INLIER,
                                           point_size=kp, point_shape="circle", precision="float32", visible=False),
            ("A", False): s.add_point_cloud("/query/kps_A/outliers", np.zeros((1, 3), np.float32), colors.OUTLIER,
                                            point_size=kp, point_shape="circle", precision="float32", visible=False),
            ("B", True): s.add_point_cloud("/query/kps_B/inliers", np.zeros((1, 3), np.float32), colors.INLIER_B,
                                           point_size=kp, point_shape="diamond", precision="float32", visible=False),
            ("B", False): s.add_point_cloud("/query/kps_B/outliers", np.zeros((1, 3), np.float32), colors.OUTLIER_B,
                                            point_size=kp, point_shape="diamond", precision="float32", visible=False),
        }
        self.rays = s.add_line_segments("/query/rays", np.zeros((1, 2, 3), np.float32), colors.INLIER,
                                        thickness=1.0, thickness_units="screen", visible=False)
        # Initial view: an overview from above and behind the cameras, looking at the middle of cloud and cameras.
        centers = scene.centers()
        target = 0.5 * (np.median(xyz, axis=0) + np.median(centers, axis=0)) if len(xyz) else np.median(centers, 0)
        away = np.median(centers, axis=0) - target
        away -= away.dot(self.up) * self.up
        if np.linalg.norm(away) < 1e-3 * ext:  # cameras all around the target: look from behind the first one
            away = -scene.pose(first).R[2]
            away -= away.dot(self.up) * self.up
        if np.linalg.norm(away) < 1e-9:
            away = np.cross(self.up, [1.0, 0.0, 0.0]) if abs(self.up[0]) < 0.9 else np.cross(self.up, [0.0, 1.0, 0.0])
        away /= np.linalg.norm(away)
        self.server.initial_camera.look_at = tuple(float(x) for x in target)
        self.server.initial_camera.position = tuple(float(x) for x in target + 0.6 * ext * away + 0.45 * ext * self.up)
        self.server.initial_camera.up = tuple(float(x) for x in self.up)
        self.target = target

    def _clicked(self, name: str) -> None:
        if self.on_click_query is not None:
            self.on_click_query(name)

    # --- updates ------------------------------------------------------------------------------------------------
    def update_split(self, results: dict[str, QueryResult]) -> None:
        """Place and colour each test frustum by its estimate (failed ones at their GT pose, in black)."""
        with self.server.atomic():
            for name, h in self.test_frustums.items():
                r = results.get(name)
                if r is None:
                    continue
                pose = r.pose if r.ok and r.pose is not None else self.scene.pose(name)
                color = colors.error_color(r.t_err, self.extent, ok=r.ok)
                wxyz, pos = viser_pose(pose)
                h.wxyz, h.position = wxyz, pos
                if color != self.test_colors.get(name):
                    h.color = color
                    self.test_colors[name] = color

    def update_query(self, name: str, results: dict[str, QueryResult | None], *, image_small: np.ndarray | None,
                     show_rays: bool, show_kps: dict[str, bool]) -> None:
        """Show the selected query: GT (with its image when the query changed), estimates, keypoints, rays."""
        scene = self.scene
        gt_pose = scene.pose(name)
        with self.server.atomic():
            if name != self.current:
                fov, aspect = frustum_params(scene.camera(name))
                self.gt.fov, self.gt.aspect = fov, aspect
                for h in self.est.values():
                    h.fov, h.aspect = fov, aspect
                self.gt.wxyz, self.gt.position = viser_pose(gt_pose)
                if image_small is not None:
                    self.gt.image = image_small
                self.gt.visible = True
                self.current = name
            lines, line_colors = [], []
            for label, h in self.est.items():
                r = results.get(label)
                if r is None or not r.ok or r.pose is None:
                    h.visible = False
                    continue
                h.wxyz, h.position = viser_pose(r.pose)
                h.visible = True
                lines.append([gt_pose.center, r.pose.center])
                line_colors.append([colors.EST_A if label == "A" else colors.EST_B] * 2)
            if lines:
                self.error_lines.points = np.asarray(lines, np.float32)
                self.error_lines.colors = np.asarray(line_colors, np.uint8)
            self.error_lines.visible = bool(lines)
            for (label, inl), h in self.kps.items():
                r = results.get(label)
                if r is None or not show_kps.get(label, False) or not len(r.xyz_N3):
                    h.visible = False
                    continue
                mask = r.inlier_mask_N if len(r.inlier_mask_N) == len(r.xyz_N3) else np.zeros(len(r.xyz_N3), bool)
                sel = r.xyz_N3[mask == inl]
                if not len(sel):
                    h.visible = False
                    continue
                h.points = sel.astype(np.float32)
                h.colors = np.tile(np.array(self._kp_colors[(label, inl)], np.uint8), (len(sel), 1))
                h.visible = True
            self._update_rays(results.get("A"), gt_pose, show_rays)

    def _update_rays(self, r: QueryResult | None, gt_pose: Pose, show: bool) -> None:
        if not show or r is None or not len(r.xyz_N3):
            self.rays.visible = False
            return
        origin = (r.pose if r.ok and r.pose is not None else gt_pose).center
        xyz = r.xyz_N3[:MAX_RAYS]
        mask = (r.inlier_mask_N if len(r.inlier_mask_N) == len(r.xyz_N3) else np.zeros(len(r.xyz_N3), bool))[:MAX_RAYS]
        segs = np.stack([np.broadcast_to(origin, xyz.shape), xyz], axis=1).astype(np.float32)
        col = np.where(mask[:, None], np.array(colors.INLIER), np.array(colors.OUTLIER)).astype(np.uint8)
        self.rays.points = segs
        self.rays.colors = np.repeat(col[:, None, :], 2, axis=1)
        self.rays.visible = True

    def set_layer_visibility(self, *, points: bool | None = None, train: bool | None = None,
                             tests: bool | None = None) -> None:
        with self.server.atomic():
            if points is not None:
                self.points.visible = points and self.scene.num_points3D > 0
            if train is not None:
                self.train_cams.visible = train and bool(self.scene.train_names)
            if tests is not None:
                for h in self.test_frustums.values():
                    h.visible = tests

    def snap_clients(self, name: str) -> None:
        """Move every connected browser's camera just behind the query's GT camera, looking where it looks."""
        pose = self.scene.pose(name)
        fwd, up = pose.R[2], -pose.R[1]
        c = pose.center
        position = c - fwd * 0.12 * self.extent + up * 0.03 * self.extent
        look_at = c + fwd * 0.3 * self.extent
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.up_direction = tuple(float(x) for x in up)
                client.camera.position = tuple(float(x) for x in position)
                client.camera.look_at = tuple(float(x) for x in look_at)


def small_image(rgb: np.ndarray, width: int = 320) -> np.ndarray:
    """A copy of ``rgb`` at most ``width`` pixels wide (for frustum textures)."""
    h, w = rgb.shape[:2]
    if w <= width:
        return rgb
    return cv2.resize(rgb, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


def _node(name: str) -> str:
    """A scene-node name for an image name (no slashes: Viser treats them as the tree)."""
    return "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in name)
