"""Full-HD queries for a default scene: a copy of SCENE whose test images (every N-th) are rendered again at a larger
size from the same poses and field of view, on a camera of their own; the map, the train images (linked) and the
mapping database stay, so a checkpoint of SCENE still loads.

    .venv/bin/python examples/hd_queries.py /tmp/pv/default /tmp/pv/hd [--width 1920 --height 1440 --every 5]
    .venv/bin/pixviz compare /tmp/pv/hd examples/pixselect_default_cpu.pt --sets sift,guided --sift-max-size 960

docs/guided.md ("Full-HD queries") has what this measured. SCENE must be made by `pixviz synth` (its
synth.json says how; `make demo` makes the default one); OUT is replaced.
"""

import argparse
import dataclasses
import json
import os
import shutil
from pathlib import Path

import numpy as np

from pixviz.data.scene import load_scene
from pixviz.synth.cameras import make_camera
from pixviz.synth.config import SynthConfig
from pixviz.synth.generate import META_FILE, FrameRenderer, _write_png


def synth_config(scene_dir: Path) -> SynthConfig:
    """The configuration ``pixviz synth`` made the scene with (its synth.json)."""
    made = json.loads((scene_dir / META_FILE).read_text())["config"]
    return SynthConfig(**{f.name: made[f.name] for f in dataclasses.fields(SynthConfig) if f.name in made})


def link_train_parts(src: Path, dst: Path, test_dirs: set[str]) -> None:
    """``images``, ``depth`` and ``semantics`` of ``dst``: the train sequences linked, the test ones empty."""
    for sub in ("images", "depth", "semantics"):
        (dst / sub).mkdir()
        for d in (src / sub).iterdir():
            if d.is_dir() and d.name not in test_dirs:
                os.symlink(d.resolve(), dst / sub / d.name)
    shutil.copy(src / "semantics" / "legend.json", dst / "semantics" / "legend.json")
    for f in ("database.db", "train.txt", "synth.json"):
        shutil.copy(src / f, dst / f)


def write_model(src: Path, dst: Path, camera, names: set[str]) -> None:
    """The model of ``src`` with ``names`` on a second camera (text files; pycolmap makes the trivial rigs)."""
    model = dst / "sparse" / "0"
    model.mkdir(parents=True)
    shutil.copy(src / "sparse/0/points3D.txt", model / "points3D.txt")
    cams = (src / "sparse/0/cameras.txt").read_text().splitlines()
    cams.append(f"2 {camera.model.name} {camera.width} {camera.height} "
                + " ".join(repr(float(v)) for v in camera.params))
    (model / "cameras.txt").write_text("\n".join(cams) + "\n")
    out, pose_line = [], True
    for line in (src / "sparse/0/images.txt").read_text().splitlines():
        if line.startswith("#"):
            out.append(line)
            continue
        parts = line.split()
        if pose_line and parts[-1] in names:
            parts[8] = "2"  # CAMERA_ID
        out.append(" ".join(parts) if pose_line else line)
        pose_line = not pose_line
    (model / "images.txt").write_text("\n".join(out) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1440)
    ap.add_argument("--every", type=int, default=5)
    a = ap.parse_args()
    scene = load_scene(a.scene)
    test = scene.test_names[:: a.every]
    shutil.rmtree(a.out, ignore_errors=True)
    a.out.mkdir(parents=True)
    link_train_parts(a.scene, a.out, {n.split("/")[0] for n in scene.test_names})
    (a.out / "test.txt").write_text("".join(n + "\n" for n in test))
    conf = dataclasses.replace(synth_config(a.scene), width=a.width, height=a.height)
    frames = FrameRenderer(conf)
    index = {n: i for i, (n, _pose, _split) in enumerate(frames.items)}
    for n in test:
        pose, ref = frames.items[index[n]][1], scene.pose(n)
        if not (np.allclose(pose.R, ref.R, atol=1e-6) and np.allclose(pose.t, ref.t, atol=1e-5)):
            raise SystemExit(f"{a.scene}: {n} has another pose than its synth.json makes")
        frame, _params = frames.render(index[n])
        _write_png(a.out / "images" / n, frame.rgb)
        depth = (a.out / "depth" / n).with_suffix(".npy")
        depth.parent.mkdir(parents=True, exist_ok=True)
        np.save(depth, frame.depth, allow_pickle=False)
        _write_png((a.out / "semantics" / n).with_suffix(".png"), frame.semantics)
        print(n, f"{a.width} x {a.height}", flush=True)
    write_model(a.scene, a.out, make_camera(conf), set(test))
    print(f"{len(test)} queries at {a.width} x {a.height} -> {a.out}")


if __name__ == "__main__":
    main()
