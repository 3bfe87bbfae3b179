"""``pixviz frames VIDEO --out SCENE``: frames from a video (OpenCV) into ``SCENE/images/``, blurred ones skipped.

Frames are taken every N-th (``--every``) or at about F per second (``--fps``); each gets a sharpness, the
variance of its Laplacian (grey), and frames under ``blur_fraction`` times the median sharpness of the taken frames
are dropped (motion blur gives SIFT little to find). When more than ``max_frames`` remain, an even subset is kept.
Frames are written as JPEG (quality 95), named ``frame00000.jpg`` by their index in the video, so that a sequential
matcher (``pixviz map --sfm ... --matcher sequential``) sees them in order.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pixviz.util import progress
from pixviz.util.atomic_io import is_writable_dir
from pixviz.util.errors import PixvizError


@dataclass
class FramesConfig:
    every: int = 0  # take every N-th frame (0: from fps)
    fps: float = 2.0  # else about this many frames per second of video
    max_frames: int = 300
    blur_fraction: float = 0.5


@dataclass
class FramesReport:
    n_video: int
    n_taken: int
    n_blurred: int
    threshold: float
    n_written: int
    out: Path


def sharpness(bgr: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image: low for blurred frames."""
    return float(cv2.Laplacian(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), cv2.CV_64F).var())


def main(conf: FramesConfig, video: Path, scene_dir: Path) -> FramesReport:
    video, scene_dir = Path(video), Path(scene_dir)
    if conf.every < 0 or (conf.every == 0 and not conf.fps > 0) or conf.max_frames < 1:
        raise PixvizError("--fps must be > 0 (or --every N >= 1) and --max-frames >= 1")
    if not video.is_file():
        raise PixvizError("video not found", path=video)
    images = scene_dir / "images"
    if images.exists() and any(images.iterdir()):
        raise PixvizError("images/ exists and is not empty; choose a new scene folder", path=images)
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise PixvizError("OpenCV cannot read this video", path=video)
    n_video = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or 0
    rate = cap.get(cv2.CAP_PROP_FPS) or 0.0
    every = conf.every if conf.every > 0 else max(1, round(rate / conf.fps)) if rate > 0 else 1
    taken: list[tuple[int, bytes, float]] = []
    index = 0
    with progress.bar(total=n_video or None, desc="frames: read", unit="frame") as pbar:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if index % every == 0:
                ok_enc, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 95])
                if ok_enc:
                    taken.append((index, buf.tobytes(), sharpness(frame)))
            index += 1
            pbar.update(1)
    cap.release()
    if not taken:
        raise PixvizError("no frame could be read from the video", path=video)
    threshold = conf.blur_fraction * float(np.median([s for _i, _b, s in taken]))
    sharp = [t for t in taken if t[2] >= threshold]
    if len(sharp) > conf.max_frames > 0:
        sharp = [sharp[k] for k in np.linspace(0, len(sharp) - 1, conf.max_frames).round().astype(int)]
    _write(sharp, scene_dir, images)
    report = FramesReport(index, len(taken), len(taken) - len([t for t in taken if t[2] >= threshold]), threshold,
                          len(sharp), images)
    print(f"frames: {report.n_written} frames -> {images} ({_taken(every, index)}; {report.n_blurred} of "
          f"{len(taken)} dropped as blurred: Laplacian variance < {threshold:.1f} = {conf.blur_fraction} x median)")
    return report


def _taken(every: int, n: int) -> str:
    return f"all {n} frames" if every == 1 else f"every {every}{'nd' if every == 2 else 'rd' if every == 3 else 'th'} of {n}"


def _write(frames: list[tuple[int, bytes, float]], scene_dir: Path, images: Path) -> None:
    scene_dir.mkdir(parents=True, exist_ok=True)
    if not is_writable_dir(scene_dir):
        raise PixvizError("cannot write here (folder is read-only)", path=scene_dir)
    tmp = Path(tempfile.mkdtemp(prefix=".images-", dir=scene_dir))
    for i, data, _s in frames:
        (tmp / f"frame{i:05d}.jpg").write_bytes(data)
    if images.exists():
        images.rmdir()  # empty (checked above)
    os.replace(tmp, images)
