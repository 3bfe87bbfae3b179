"""``pixviz map SCENE --sfm incremental|global``: structure from motion when no poses are given (pycolmap).

For a scene folder holding only ``images/`` (photos, or frames from ``pixviz frames``): SIFT, matching (exhaustive
for photos, sequential for video frames), then pycolmap's incremental mapper or its global mapper (GLOMAP); the
model with the most registered images is kept. Images with the same size and the same EXIF camera (make, model,
focal length) share one camera (:func:`camera_groups`): a video's frames one, two phones two, a zoomed photo its own. The split comes after mapping: every ``test_every``-th registered image (by name) is a test image, so that
test poses come from the same reconstruction, as Cambridge Landmarks' do; the test images' observations are then
taken out of the tracks (points left with fewer than two are dropped), as ``pixviz map`` makes points from train
images only. Writes ``sparse/0/``, ``database.db``, ``train.txt``, ``test.txt``; ``train``, ``localize``,
``compare`` and ``view`` then work on the folder unchanged.
"""

from __future__ import annotations

import itertools
import shutil
import sqlite3
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pycolmap
from PIL import Image

from pixviz.data.formats.splits import write_split
from pixviz.data.scene import write_scene_model
from pixviz.data.sfm import match_pairs, resolve_threads, sequential_pairs
from pixviz.util import progress
from pixviz.util.atomic_io import atomic_write, is_writable_dir
from pixviz.util.errors import PixvizError
from pixviz.util.stopwatch import Stopwatch, format_seconds, stage

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass
class SfmConfig:
    """Settings of mapping without poses."""

    sfm: Literal["incremental", "global"] = "incremental"
    # exhaustive: every pair (photos); sequential: each image with the next `overlap` by name (video frames).
    matcher: Literal["exhaustive", "sequential"] = "exhaustive"
    overlap: int = 10
    max_image_size: int = 1600
    max_num_features: int = 8192
    test_every: int = 8
    num_threads: int = -1
    seed: int = 0


@dataclass
class SfmReport:
    n_images: int
    n_registered: int
    n_points3D: int
    mean_reproj_error: float
    n_train: int
    n_test: int
    seconds: dict[str, float] = field(default_factory=dict)


def list_images(image_dir: Path) -> list[str]:
    """Image files below ``image_dir`` (relative POSIX paths, sorted)."""
    return sorted(p.relative_to(image_dir).as_posix() for p in image_dir.rglob("*")
                  if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


# The EXIF tags that say which camera took a photo: Make, Model (IFD0) and FocalLength, FocalLengthIn35mmFilm (Exif IFD).
_EXIF_CAMERA = ((0, 271), (0, 272), (0x8769, 37386), (0x8769, 41989))


def _camera_key(path: Path) -> tuple:
    """What decides a shared camera: the image size and its EXIF camera (None where it has none: video frames)."""
    with Image.open(path) as im:
        exif = im.getexif()
        tags = tuple((exif.get_ifd(ifd) if ifd else exif).get(tag) for ifd, tag in _EXIF_CAMERA)
        return (im.size, *(str(t) if t is not None else None for t in tags))


def camera_groups(image_dir: Path, names: list[str]) -> list[list[str]]:
    """Images that share one camera: the same size and the same EXIF camera (make, model, focal length); a
    video's frames (one size, no EXIF) are one group, Internet photos mostly one each. In first-name order."""
    groups: dict[tuple, list[str]] = {}
    for n in names:
        groups.setdefault(_camera_key(image_dir / n), []).append(n)
    return list(groups.values())


def _extract(db: Path, image_dir: Path, groups: list[list[str]], ext: pycolmap.FeatureExtractionOptions) -> None:
    """SIFT into ``db``, a few images per pycolmap call for a progress bar with counts; a group's first call makes
    its camera, the rest of the group reuses it (``existing_camera_id``)."""
    chunk = 8
    with progress.bar(total=sum(map(len, groups)), desc="map: SIFT", unit="img") as pbar:
        for group in groups:
            reader = pycolmap.ImageReaderOptions()
            for i in range(0, len(group), chunk):
                pycolmap.extract_features(db, image_dir, image_names=group[i : i + chunk],
                                          camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                          extraction_options=ext, device=pycolmap.Device.cpu)
                if i == 0:
                    reader.existing_camera_id = _camera_id(db, group[0])
                pbar.update(len(group[i : i + chunk]))


def _camera_id(db: Path, name: str) -> int:
    # a plain connection: the database was just written (sfm.read_only_database is for a finished scene's)
    con = sqlite3.connect(db)
    try:
        return int(con.execute("SELECT camera_id FROM images WHERE name = ?", (name,)).fetchone()[0])
    finally:
        con.close()


# What makes a folder more than images: a COLMAP model (sparse/ or the files at its root) or Cambridge's lists.
_POSE_FILES = ("sparse", "cameras.txt", "cameras.bin", "images.txt", "images.bin", "dataset_train.txt")


def images_only(scene_dir: Path) -> bool:
    """The folder holds ``images/`` and no poses (SPEC's third scene format): `pixviz map` maps it with SfM."""
    scene_dir = Path(scene_dir)
    return (scene_dir / "images").is_dir() and not any((scene_dir / f).exists() for f in _POSE_FILES)


def _check(scene_dir: Path) -> tuple[Path, list[str]]:
    image_dir = scene_dir / "images"
    if not image_dir.is_dir():
        raise PixvizError("no images/ folder to map", path=scene_dir)
    if (scene_dir / "sparse").exists():
        raise PixvizError("the scene has a model already (sparse/): `pixviz map` without --sfm maps it with its "
                          "poses", path=scene_dir / "sparse")
    if not is_writable_dir(scene_dir):
        raise PixvizError("scene folder is not writable", path=scene_dir)
    names = list_images(image_dir)
    if len(names) < 3:
        raise PixvizError(f"structure from motion needs at least 3 images, found {len(names)}", path=image_dir)
    return image_dir, names


def reconstruct(conf: SfmConfig, image_dir: Path, names: list[str], work: Path, clock: Stopwatch
                ) -> pycolmap.Reconstruction:
    """SIFT, matching and mapping in ``work`` (which keeps ``database.db``); the largest model."""
    pycolmap.logging.minloglevel = 2
    db = work / "database.db"
    ext = pycolmap.FeatureExtractionOptions()
    ext.max_image_size, ext.sift.max_num_features = conf.max_image_size, conf.max_num_features
    if conf.num_threads > 0:
        ext.num_threads = conf.num_threads
    with stage(clock, "SIFT"):
        _extract(db, image_dir, camera_groups(image_dir, names), ext)
    # COLMAP's sequential matcher's pairs (quadratic overlap on, no loop detection), or every pair
    pairs = (sequential_pairs(names, conf.overlap, quadratic=True) if conf.matcher == "sequential"
             else list(itertools.combinations(names, 2)))
    with stage(clock, "matching"):
        match_pairs(db, pairs, work, num_threads=resolve_threads(conf.num_threads), seed=conf.seed,
                    desc=f"map: match ({conf.matcher})")
    out = work / "models"
    out.mkdir()
    with stage(clock, f"{conf.sfm} mapping"), progress.bar(total=len(names), desc=f"map: {conf.sfm} SfM",
                                                            unit="img") as pbar:
        if conf.sfm == "global":
            models = pycolmap.global_mapping(db, image_dir, out)
            pbar.update(len(names))
        else:
            opts = pycolmap.IncrementalPipelineOptions()
            opts.random_seed = conf.seed
            models = pycolmap.incremental_mapping(db, image_dir, out, options=opts,
                                                  next_image_callback=lambda: pbar.update(1))
    if not models:
        raise PixvizError(f"no image registered ({len(names)} images): usual causes are too little overlap between "
                          "views, blur, or texture-less views", path=image_dir)
    return max(models.values(), key=lambda r: r.num_reg_images())


def split_registered(rec: pycolmap.Reconstruction, test_every: int) -> tuple[list[str], list[str]]:
    """Every ``test_every``-th registered image by name is a test image (the first is a train image)."""
    names = sorted(img.name for img in rec.images.values() if img.has_pose)
    test = set(names[test_every - 1 :: test_every]) if test_every > 0 else set()
    return [n for n in names if n not in test], [n for n in names if n in test]


def drop_test_observations(rec: pycolmap.Reconstruction, test: list[str]) -> None:
    """Take the test images out of every track; points seen by fewer than two train images go."""
    by_name = {img.name: i for i, img in rec.images.items()}
    for name in test:
        img_id = by_name[name]
        for idx, p2 in enumerate(rec.images[img_id].points2D):
            if p2.has_point3D():
                pid = p2.point3D_id
                if rec.points3D[pid].track.length() <= 2:
                    rec.delete_point3D(pid)
                else:
                    rec.delete_observation(img_id, idx)
    for pid in [pid for pid, p in rec.points3D.items() if p.track.length() < 2]:
        rec.delete_point3D(pid)
    rec.update_point_3d_errors()


def main(conf: SfmConfig, scene_dir: Path, *, clock: Stopwatch | None = None) -> SfmReport:
    """Map the images of ``scene_dir`` without poses; write the model, database and split into it."""
    scene_dir = Path(scene_dir)
    clock = clock if clock is not None else Stopwatch()
    image_dir, names = _check(scene_dir)
    with tempfile.TemporaryDirectory(prefix="pixviz-sfm-") as tmp:
        rec = reconstruct(conf, image_dir, names, Path(tmp), clock)
        n_reg = rec.num_reg_images()
        if n_reg < 3:
            raise PixvizError(f"only {n_reg} of {len(names)} images registered: usual causes are too little overlap "
                              "between views, blur, or texture-less views", path=image_dir)
        train, test = split_registered(rec, conf.test_every)
        drop_test_observations(rec, test)
        write_scene_model(scene_dir, rec)
        atomic_write(scene_dir / "database.db", lambda p: shutil.copyfile(Path(tmp) / "database.db", p))
    write_split(scene_dir / "train.txt", train)
    write_split(scene_dir / "test.txt", test)
    report = SfmReport(len(names), n_reg, rec.num_points3D(),
                       float(rec.compute_mean_reprojection_error()) if rec.num_points3D() else float("nan"),
                       len(train), len(test), dict(clock.seconds))
    print(f"map --sfm {conf.sfm}: {n_reg} of {len(names)} images registered ({len(train)} train, {len(test)} test), "
          f"{report.n_points3D} points, mean reprojection error {report.mean_reproj_error:.3f} px -> "
          f"{scene_dir / 'sparse' / '0'} ({', '.join(f'{k} {format_seconds(v)}' for k, v in clock.seconds.items())})")
    return report
