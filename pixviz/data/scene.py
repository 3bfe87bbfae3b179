"""The in-memory scene: a ``pycolmap.Reconstruction`` plus the split, image folder and optional GT rasters.

:func:`load_scene` auto-detects the folder format (SPEC.md, "Scene directory"): a COLMAP model in ``sparse/0/``,
``sparse/`` or the folder itself, or a Cambridge Landmarks folder (``dataset_train.txt``, ``dataset_test.txt``,
``reconstruction.nvm``).
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np
import pycolmap
from PIL import Image, UnidentifiedImageError

from pixviz.data.formats import cambridge, colmap, nvm, splits
from pixviz.data.geometry import Pose
from pixviz.data.images import read_gray, read_rgb
from pixviz.util.arrays import check_array
from pixviz.util.errors import PixvizError

_logger = logging.getLogger(__name__)

SceneKind = Literal["colmap", "cambridge"]
LEGEND_FILE = "legend.json"


@dataclass
class Scene:
    """A posed image set with its sparse model.

    Attributes:
        root: The scene folder.
        reconstruction: Cameras, posed images and 3D points (with their 2D observations).
        image_dir: Folder that image names are relative to.
        train_names: Images of the train split (sorted).
        test_names: Images of the test split (sorted).
        kind: The format the scene was read from.
        model_dir: Where the COLMAP model lives (None for Cambridge scenes).
        split_source: How the split was decided, for ``info``.
    """

    root: Path
    reconstruction: pycolmap.Reconstruction
    image_dir: Path
    train_names: list[str]
    test_names: list[str]
    kind: SceneKind = "colmap"
    model_dir: Path | None = None
    split_source: str = ""
    _by_name: dict[str, int] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._by_name = {img.name: img_id for img_id, img in self.reconstruction.images.items()}

    # --- images and cameras -------------------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return sorted(self._by_name)

    def image(self, name: str) -> pycolmap.Image:
        try:
            return self.reconstruction.images[self._by_name[name]]
        except KeyError:
            raise PixvizError(f"image {name!r} is not in the scene", path=self.root) from None

    def camera(self, name: str) -> pycolmap.Camera:
        return self.reconstruction.cameras[self.image(name).camera_id]

    def pose(self, name: str) -> Pose:
        return Pose.from_rigid3d(self.image(name).cam_from_world())

    def image_path(self, name: str) -> Path:
        return self.image_dir / name

    def load_rgb(self, name: str) -> np.ndarray:
        """The image as HxWx3 uint8 RGB."""
        return read_rgb(self.image_path(name))

    def observations(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The image's 2D observations of map points.

        Returns:
            ``(uv_N2, xyz_N3, point3D_ids_N)``: pixel coordinates (COLMAP convention), 3D points, their ids.
        """
        img = self.image(name)
        pts = [p for p in img.points2D if p.has_point3D()]
        if not pts:
            return np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        uv = np.array([p.xy for p in pts], dtype=np.float64)
        ids = np.array([p.point3D_id for p in pts], dtype=np.int64)
        xyz = np.array([self.reconstruction.points3D[i].xyz for i in ids], dtype=np.float64)
        return uv, xyz, ids

    # --- 3D points ----------------------------------------------------------------------------------------------
    @cached_property
    def points(self) -> dict[str, np.ndarray]:
        """All 3D points as arrays: ``ids`` (N), ``xyz`` (N, 3) float64, ``rgb`` (N, 3) uint8, ``error`` (N),
        ``track_length`` (N)."""
        pts = self.reconstruction.points3D
        ids = np.array(sorted(pts), dtype=np.int64)
        return {
            "ids": ids,
            "xyz": np.array([pts[i].xyz for i in ids], dtype=np.float64).reshape(-1, 3),
            "rgb": np.array([pts[i].color for i in ids], dtype=np.uint8).reshape(-1, 3),
            "error": np.array([pts[i].error for i in ids], dtype=np.float64),
            "track_length": np.array([pts[i].track.length() for i in ids], dtype=np.int64),
        }

    @property
    def num_points3D(self) -> int:
        return self.reconstruction.num_points3D()

    def centers(self, names: list[str] | None = None) -> np.ndarray:
        """Camera centres (N, 3) of ``names`` (default: all images, sorted by name)."""
        return np.array([self.pose(n).center for n in (names if names is not None else self.names)]).reshape(-1, 3)

    def extent(self) -> float:
        """Scene size: the diagonal of the bounding box of camera centres and the central 98% of points."""
        xyz = [self.centers()]
        if self.num_points3D:
            p = self.points["xyz"]
            lo, hi = np.percentile(p, 1, axis=0), np.percentile(p, 99, axis=0)
            xyz.append(p[((p >= lo) & (p <= hi)).all(1)])
        allp = np.concatenate(xyz)
        return float(np.linalg.norm(allp.max(0) - allp.min(0))) if len(allp) else 0.0

    def fingerprint(self) -> str:
        """A hash of the train images' names, poses and cameras: what a checkpoint is tied to."""
        h = hashlib.sha256()
        for name in self.train_names:
            pose, cam = self.pose(name), self.camera(name)
            h.update(name.encode())
            h.update(np.round(np.concatenate([pose.R.ravel(), pose.t]), 5).tobytes())
            h.update(f"{cam.model.name}{cam.width}x{cam.height}".encode())
            h.update(np.round(np.asarray(cam.params), 3).tobytes())
        return h.hexdigest()[:16]

    # --- optional GT rasters (synthetic scenes) ---------------------------------------------------------------
    @property
    def depth_dir(self) -> Path:
        return self.root / "depth"

    @property
    def semantics_dir(self) -> Path:
        return self.root / "semantics"

    @property
    def has_depth(self) -> bool:
        return self.depth_dir.is_dir()

    @property
    def has_semantics(self) -> bool:
        return (self.semantics_dir / LEGEND_FILE).is_file()

    def depth(self, name: str) -> np.ndarray:
        """GT z-depth (H, W) float32 in scene units; non-finite or <= 0 where invalid (sky)."""
        path = (self.depth_dir / name).with_suffix(".npy")
        if not path.is_file():
            raise PixvizError("no depth map for this image", path=path)
        try:  # mapped first: the header's shape and type are checked before the data is read
            depth = np.load(path, allow_pickle=False, mmap_mode="r")
        except (OSError, ValueError, EOFError) as e:
            raise PixvizError(f"unreadable depth map ({str(e).splitlines()[0][:160]})", path=path) from None
        return np.array(check_array(depth, path=path, name="the depth map", kinds="f", shape=self._size(name)),
                        np.float32)

    def semantics(self, name: str) -> np.ndarray:
        """GT class map (H, W) uint8; see :attr:`semantic_classes`."""
        path = (self.semantics_dir / name).with_suffix(".png")
        return check_array(read_gray(path), path=path, name="the class map", kinds="u", shape=self._size(name))

    def _size(self, name: str) -> tuple[int, int]:
        cam = self.camera(name)
        return int(cam.height), int(cam.width)

    @cached_property
    def semantic_classes(self) -> dict[int, dict]:
        """Class id -> ``{"name": str, "color": [r, g, b], ...}`` from ``semantics/legend.json``."""
        path = self.semantics_dir / LEGEND_FILE
        if not path.is_file():
            return {}
        try:
            legend = json.loads(path.read_text())
            return {int(c["id"]): c for c in legend["classes"]}
        except (ValueError, KeyError, TypeError) as e:
            raise PixvizError(f"malformed legend ({e})", path=path) from None


def _check_model_name(name: str, model_dir: Path) -> None:
    text = model_dir / "images.txt"
    if not text.is_file():
        splits.check_image_name(name, path=model_dir / "images.bin")
        return
    try:
        splits.check_image_name(name, path=text)
    except PixvizError:  # name the line: an image's first line ends with its name
        with open(text, encoding="utf-8", errors="replace") as f:
            line = next((k for k, row in enumerate(f, start=1) if row.split()[-1:] == [name]), None)
        splits.check_image_name(name, path=text, line=line)


def _split_from_files(root: Path, names: list[str]) -> tuple[list[str], list[str], str]:
    known = set(names)
    train_f, test_f = root / "train.txt", root / "test.txt"
    if train_f.is_file() or test_f.is_file():
        test = splits.read_split(test_f, known) if test_f.is_file() else []
        train = splits.read_split(train_f, known) if train_f.is_file() else sorted(known - set(test))
        overlap = set(train) & set(test)
        if overlap:
            raise PixvizError(f"{len(overlap)} images are in both train.txt and test.txt, e.g. {min(overlap)!r}", path=test_f)
        return sorted(train), sorted(test), "train.txt/test.txt"
    # No split files: every 8th image (sorted by name) is a test image, the common convention.
    test = sorted(names)[::8]
    return sorted(known - set(test)), test, "every 8th image (no train.txt/test.txt)"


def load_scene(root: str | Path) -> Scene:
    """Load a scene folder of either format.

    Raises:
        PixvizError: for a missing folder, an unknown layout or malformed files.
    """
    root = Path(root)
    if not root.exists():
        raise PixvizError("scene folder not found", path=root)
    if not root.is_dir():
        raise PixvizError("not a folder", path=root)
    if (root / "dataset_train.txt").is_file():
        return _load_cambridge(root)
    model_dir = colmap.find_model_dir(root)
    if model_dir is None:
        raise PixvizError(
            "not a scene folder: no COLMAP model (sparse/0/, sparse/ or cameras/images/points3D here) "
            "and no Cambridge dataset_train.txt",
            path=root,
        )
    rec = colmap.read_model(model_dir)
    image_dir = root / "images" if (root / "images").is_dir() else root
    names = sorted(img.name for img in rec.images.values())
    if not names:
        raise PixvizError("the model has no images", path=model_dir)
    for name in names:
        _check_model_name(name, model_dir)
    train, test, source = _split_from_files(root, names)
    return Scene(root, rec, image_dir, train, test, kind="colmap", model_dir=model_dir, split_source=source)


def build_reconstruction(
    cameras: dict[int, pycolmap.Camera],
    images: list[tuple[int, str, int, Pose]],
    *,
    keypoints: dict[int, np.ndarray] | None = None,
) -> pycolmap.Reconstruction:
    """A reconstruction of posed images (no points yet).

    Args:
        cameras: camera id -> camera (its ``camera_id`` is set from the key).
        images: ``(image_id, name, camera_id, world-to-camera pose)``.
        keypoints: optional image id -> (N, 2) 2D points, for adding observations afterwards.
    """
    rec = pycolmap.Reconstruction()
    for cam_id, cam in cameras.items():
        cam.camera_id = cam_id
        rec.add_camera_with_trivial_rig(cam)
    for img_id, name, cam_id, pose in images:
        kps = np.zeros((0, 2)) if keypoints is None else keypoints.get(img_id, np.zeros((0, 2)))
        img = pycolmap.Image(name=name, keypoints=np.asarray(kps, dtype=np.float64), camera_id=cam_id, image_id=img_id)
        rec.add_image_with_trivial_frame(img, pose.to_rigid3d())
    return rec


def _image_size(path: Path) -> tuple[int, int]:
    if not path.is_file():
        raise PixvizError("image file not found", path=path)
    try:
        with Image.open(path) as im:
            return im.size
    except (UnidentifiedImageError, OSError) as e:
        raise PixvizError(f"not a readable image ({e})", path=path) from None


def _load_cambridge(root: Path) -> Scene:
    train_list = cambridge.read_pose_list(root / "dataset_train.txt")
    test_list = cambridge.read_pose_list(root / "dataset_test.txt") if (root / "dataset_test.txt").is_file() else []
    nvm_path = root / "reconstruction.nvm"
    model = nvm.read_nvm(nvm_path) if nvm_path.is_file() else nvm.NvmModel([], [])
    # NVM names end .jpg where the images and lists use .png: match on the name without extension.
    nvm_by_stem = {str(Path(cambridge.normalize_name(c.name)).with_suffix("")): k for k, c in enumerate(model.cameras)}
    median_focal = float(np.median([c.focal for c in model.cameras])) if model.cameras else None

    cameras: dict[int, pycolmap.Camera] = {}
    images: list[tuple[int, str, int, Pose]] = []
    nvm_to_image_id: dict[int, int] = {}
    seen: set[str] = set()
    for img_id, (name, pose) in enumerate(train_list + test_list, start=1):
        if name in seen:
            raise PixvizError(f"image {name!r} is listed twice", path=root / "dataset_test.txt")
        seen.add(name)
        w, h = _image_size(root / name)
        k = nvm_by_stem.get(str(Path(name).with_suffix("")))
        if k is not None:
            focal, radial = model.cameras[k].focal, model.cameras[k].radial
            nvm_to_image_id[k] = img_id
        else:
            # Test images are not in the NVM: use the train cameras' median focal (or a 60-degree FOV).
            focal, radial = (median_focal or 0.5 * w / np.tan(np.radians(30))), 0.0
        # VisualSFM's radial term undistorts measured points: n_u = n_d (1 + r |n_d|^2). COLMAP's RADIAL distorts,
        # n_d = n_u (1 + k1 |n_u|^2 + k2 |n_u|^4); the series inverse gives k1 = -r (what kapture uses, first
        # order), k2 = 3 r^2. On the Aachen cameras (r ~0.08) the first order alone left 0.6 px at half the image
        # radius and 11 px in the corners; with k2, tests/test_formats.py's residual falls from 9% to under 3% of
        # the distortion (first order alone fails it).
        cameras[img_id] = pycolmap.Camera(model="RADIAL", width=w, height=h,
                                          params=[focal, w / 2, h / 2, -radial, 3.0 * radial**2])
        images.append((img_id, name, img_id, pose))

    # Observations: NVM x, y are measured from the image centre.
    obs_per_image: dict[int, list[tuple[float, float]]] = {}
    tracks: list[list[tuple[int, int]]] = []
    for p in model.points:
        track = []
        for cam_idx, _feat, x, y in p.observations:
            img_id = nvm_to_image_id.get(cam_idx)
            if img_id is None:
                continue
            cam = cameras[img_id]
            lst = obs_per_image.setdefault(img_id, [])
            track.append((img_id, len(lst)))
            lst.append((x + cam.width / 2, y + cam.height / 2))
        tracks.append(track)
    keypoints = {i: np.array(v).reshape(-1, 2) for i, v in obs_per_image.items()}
    rec = build_reconstruction(cameras, images, keypoints=keypoints)
    for p, track in zip(model.points, tracks):
        if len(track) >= 2:
            rec.add_point3D(p.xyz, pycolmap.Track([pycolmap.TrackElement(i, j) for i, j in track]), p.rgb)
    train = sorted(n for n, _ in train_list)
    test = sorted(n for n, _ in test_list)
    return Scene(root, rec, root, train, test, kind="cambridge", split_source="dataset_train.txt/dataset_test.txt")


def write_scene_model(scene_root: Path, rec: pycolmap.Reconstruction, *, text: bool = True) -> Path:
    """Write ``rec`` as the scene's model in ``SCENE/sparse/0`` (atomically)."""
    return colmap.write_model(rec, Path(scene_root) / "sparse" / "0", text=text)
