"""``pixviz synth``: render the embedded landmark scene and map it.

Writes a scene folder in the COLMAP format (SPEC.md, format 1)::

    OUT/images/seqK/frameNNNNN.png      RGB
    OUT/depth/seqK/frameNNNNN.npy       z-depth, float32, metres; inf where the ray meets the sky
    OUT/semantics/seqK/frameNNNNN.png   class map, uint8; classes in OUT/semantics/legend.json
    OUT/train.txt, OUT/test.txt         the split (separate walks)
    OUT/sparse/0/                       GT poses and intrinsics; 3D points from `pixviz map` (pycolmap)
    OUT/database.db                     the mapping step's features and matches
    OUT/synth.json                      the configuration and per-image settings (exposure, occluders)

Everything is written to a temporary folder beside OUT and moved into place only when complete; an existing OUT is
replaced only with ``overwrite``. The same configuration (seed included) gives the same bytes for everything
rendered.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from pixviz import __version__
from pixviz.data import sfm
from pixviz.data.formats.splits import write_split
from pixviz.synth.config import PRESETS, SynthConfig, preset  # noqa: F401  (re-exported)
from pixviz.util import progress
from pixviz.util.atomic_io import atomic_write_text, is_writable_dir
from pixviz.util.errors import PixvizError
from pixviz.util.stopwatch import Stopwatch, stage

_logger = logging.getLogger(__name__)

META_FILE = "synth.json"


def legend() -> dict:
    from pixviz.synth.world import CLASSES  # lazy: pixviz.synth.world costs 1.4 s at import (measured)

    return {"classes": [{"id": i, "name": n, "color": list(c)} for i, n, c in CLASSES]}


def _write_png(path: Path, img: np.ndarray) -> None:
    # Inside the temporary scene folder: no per-file atomic rename or fsync needed (the folder is swapped whole).
    arr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise PixvizError("could not encode image", path=path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buf.tobytes())


def posed_items(conf: SynthConfig):
    """The images of ``conf`` as ``(name, world-to-camera pose, split)`` in render order, and their camera."""
    from pixviz.synth.cameras import (  # lazy: pixviz.synth.cameras costs 1.1 s at import (measured)
        make_camera,
        sequences,
    )

    items = [(name, pose, seq.split) for seq in sequences(conf) for name, pose in zip(seq.image_names(), seq.poses)]
    return items, make_camera(conf)


def write_posed_model(conf: SynthConfig, root: Path) -> None:
    """The scene folder's model (GT poses, intrinsics, no points) and split files, as :func:`render_scene` writes."""
    from pixviz.data.scene import (  # lazy: pixviz.data.scene costs 198 ms at import (measured)
        build_reconstruction,
        write_scene_model,
    )

    items, camera = posed_items(conf)
    images = [(i, name, 1, pose) for i, (name, pose, _s) in enumerate(items, start=1)]
    write_scene_model(root, build_reconstruction({1: camera}, images))
    write_split(root / "train.txt", [n for n, _p, s in items if s == "train"])
    write_split(root / "test.txt", [n for n, _p, s in items if s == "test"])


class FrameRenderer:
    """Renders image ``index`` of ``conf`` exactly as ``pixviz synth`` does (same world, noise and occluders)."""

    def __init__(self, conf: SynthConfig) -> None:
        from pixviz.synth.render import Renderer  # lazy: pixviz.synth.render costs 1.4 s at import (measured)
        from pixviz.synth.world import World  # lazy: pixviz.synth.world costs 1.4 s at import (measured)

        self.conf = conf
        self.items, camera = posed_items(conf)
        self.world = World(conf)
        self.renderer = Renderer(self.world, camera, conf.supersample)

    def render(self, index: int):
        """The frame (``rgb``, ``depth``, ``semantics``) and its settings of image ``index`` (0-based)."""
        pose = self.items[index][1]
        params = self.world.frame_params(index)
        frame = self.renderer.render(pose, self.world.frame_geometry(index, pose), params,
                                     np.random.default_rng([self.conf.seed, 4, index]))
        return frame, params

    def write(self, index: int, root: Path):
        """Render image ``index`` and write its RGB, depth and classes under ``root``; returns its settings."""
        name = self.items[index][0]
        frame, params = self.render(index)
        _write_png(root / "images" / name, frame.rgb)
        depth_path = (root / "depth" / name).with_suffix(".npy")
        depth_path.parent.mkdir(parents=True, exist_ok=True)
        np.save(depth_path, frame.depth, allow_pickle=False)
        _write_png((root / "semantics" / name).with_suffix(".png"), frame.semantics)
        return params


def render_scene(conf: SynthConfig, root: Path, *, clock: Stopwatch | None = None) -> dict:
    """Render every image of ``conf`` into the (empty) folder ``root`` and write the posed model and split.

    Returns:
        The metadata written to ``synth.json``.
    """
    root = Path(root)
    frames = FrameRenderer(conf)
    per_image = {}
    with stage(clock, "render"), progress.bar(total=len(frames.items), desc="synth: render", unit="img") as pbar:
        for index, (name, _pose, _split) in enumerate(frames.items):
            params = frames.write(index, root)
            per_image[name] = {"gain": round(params.gain, 6), "people": params.n_people, "cars": params.n_cars}
            pbar.update(1)

    write_posed_model(conf, root)
    atomic_write_text(root / "semantics" / "legend.json", json.dumps(legend(), indent=2) + "\n")
    meta = {
        "generator": "pixviz synth",
        "version": __version__,
        "config": dataclasses.asdict(conf),
        "units": "metres, z up",
        "images": per_image,
    }
    atomic_write_text(root / META_FILE, json.dumps(meta, indent=1) + "\n")
    return meta


def validate(conf: SynthConfig) -> None:
    """Reject settings that cannot make a scene, with one clear message."""
    problems = []
    if conf.width < 16 or conf.height < 16:
        problems.append(f"image size {conf.width}x{conf.height} is too small (at least 16x16)")
    if not 10.0 <= conf.hfov_deg <= 120.0:
        problems.append(f"hfov_deg {conf.hfov_deg} is outside [10, 120]")
    if not abs(conf.distortion) <= 0.5:
        problems.append(f"distortion {conf.distortion} is outside [-0.5, 0.5]")
    if min(conf.n_train_seqs, conf.train_per_seq) < 1 or min(conf.n_test_seqs, conf.test_per_seq) < 0:
        problems.append("need at least one train sequence with one frame")
    if conf.map and conf.n_train_seqs * conf.train_per_seq < 2:
        problems.append("mapping needs at least 2 train images")
    if not 1 <= conf.supersample <= 8:
        problems.append(f"supersample {conf.supersample} is outside [1, 8]")
    if conf.facade_ppm <= 0 or conf.step <= 0 or conf.eye_height <= 0:
        problems.append("facade_ppm, step and eye_height must be positive")
    if min(conf.max_people, conf.max_cars) < 0 or conf.exposure < 0 or conf.noise < 0:
        problems.append("max_people, max_cars, exposure and noise cannot be negative")
    if problems:
        raise PixvizError("bad synth settings: " + "; ".join(problems))


def _check_out(out: Path, overwrite: bool) -> None:
    if out.is_symlink():
        raise PixvizError("output is a symbolic link; give the folder itself", path=out)
    if out.exists() and not out.is_dir():
        raise PixvizError("output exists and is not a folder", path=out)
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise PixvizError("output folder exists and is not empty; pass --overwrite to replace it", path=out)
        here, target = Path.cwd().resolve(), out.resolve()
        if target == Path(target.anchor) or target == Path.home().resolve() or here.is_relative_to(target):
            raise PixvizError("refusing to replace this folder (it holds the current folder, or is home or /)",
                              path=out)
    # Check the nearest existing folder before creating anything (read-only data folders stay untouched).
    existing = out.parent
    while not existing.exists():
        existing = existing.parent
    if not is_writable_dir(existing):
        raise PixvizError("cannot write here (folder is read-only)", path=existing)
    out.parent.mkdir(parents=True, exist_ok=True)


def _swap_in(tmp: Path, out: Path) -> None:
    """Move the complete ``tmp`` to ``out``; an existing ``out`` goes only after the new one is in place."""
    if not out.exists():
        try:
            os.replace(tmp, out)
        except OSError as e:  # another run filled OUT meanwhile
            raise PixvizError(f"output folder was filled by someone else while generating ({e.strerror})",
                              path=out) from None
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    os.replace(out, old)  # a folder may be renamed onto an empty folder
    try:
        os.replace(tmp, out)
    except OSError:
        os.replace(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def main(conf: SynthConfig, out: Path, *, overwrite: bool = False, clock: Stopwatch | None = None,
         prior=None) -> Path:
    """Generate the synthetic scene of ``conf`` into ``out`` (rendered, then mapped unless ``conf.map`` is off).

    ``clock`` collects the seconds of each stage (render, SIFT, matching, triangulation); ``prior``, a
    :class:`~pixviz.data.compact_map.CompactMap` of these images, replaces matching and triangulation when it fits.

    Raises:
        PixvizError: ``out`` exists and is not empty (without ``overwrite``), is not a folder, or is not writable.

    Returns:
        The scene folder.
    """
    validate(conf)
    out = Path(out).absolute()
    _check_out(out, overwrite)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.synth-", dir=out.parent))
    try:
        render_scene(conf, tmp, clock=clock)
        if conf.map:
            mconf = sfm.MapConfig(matcher=conf.matcher, num_neighbors=conf.num_neighbors,
                                      max_num_features=conf.max_num_features)
            sfm.main(mconf, tmp, clock=clock, prior=prior)
        _swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _logger.info("synthetic scene written to %s", out)
    return out
