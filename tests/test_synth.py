"""The embedded synthetic scene: determinism, GT consistency (depth, poses, points), semantics, CLI safety."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pixviz.data.geometry import project, unproject
from pixviz.data.scene import load_scene
from pixviz.synth import generate
from pixviz.synth.config import SynthConfig, preset
from pixviz.synth.world import World

from .helpers import run_cli

# Smaller than tiny: a handful of small images, no mapping. Cheap enough to generate several times.
MICRO = SynthConfig(width=96, height=72, n_train_seqs=1, train_per_seq=3, n_test_seqs=1, test_per_seq=1,
                    supersample=2, facade_ppm=16.0, max_people=4, max_cars=1, map=False)
MICRO_ARGS = ["--width", "96", "--height", "72", "--n-train-seqs", "1", "--train-per-seq", "2", "--n-test-seqs", "1",
              "--test-per-seq", "1", "--facade-ppm", "12", "--no-map"]
STATIC = ("facade", "repetitive-facade", "ground", "grass")


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _class_id(scene, name: str) -> int:
    return next(i for i, c in scene.semantic_classes.items() if c["name"] == name)


def _surface_distance(geom_tris: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Distance of each point to the nearest triangle (exact, brute force)."""
    F, N = len(geom_tris), len(X)
    tris = np.repeat(geom_tris[None], N, axis=0).reshape(-1, 3, 3)
    pts = np.repeat(X, F, axis=0)
    closest = trimesh.triangles.closest_point(tris, pts)
    return np.linalg.norm(closest - pts, axis=1).reshape(N, F).min(axis=1)


# --- determinism and layout -----------------------------------------------------------------------------------------
def test_same_seed_same_bytes_other_seed_other_images(tmp_path):
    a = generate.main(MICRO, tmp_path / "a")
    b = generate.main(MICRO, tmp_path / "b")
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys()
    assert any(k.startswith("images/") for k in fa) and any(k.startswith("depth/") for k in fa)
    for k in fa:
        assert fa[k] == fb[k], k
    c = generate.main(SynthConfig(**{**MICRO.__dict__, "seed": 1}), tmp_path / "c")
    fc = _files(c)
    assert fc.keys() == fa.keys()
    assert all(fc[k] != fa[k] for k in fa if k.startswith("images/"))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folders left


def test_tiny_layout(tiny_scene):
    scene = load_scene(tiny_scene)
    assert (len(scene.train_names), len(scene.test_names)) == (40, 12)
    assert not set(scene.train_names) & set(scene.test_names)
    assert {n.split("/")[0] for n in scene.train_names}.isdisjoint({n.split("/")[0] for n in scene.test_names})
    assert scene.has_depth and scene.has_semantics
    names = [c["name"] for _, c in sorted(scene.semantic_classes.items())]
    assert names == ["sky", "facade", "repetitive-facade", "ground", "grass", "tree", "person", "car"]
    legend = json.loads((tiny_scene / "semantics" / "legend.json").read_text())
    assert all(len(c["color"]) == 3 for c in legend["classes"])
    cam = scene.camera(scene.train_names[0])
    assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == (320, 240)
    assert abs(np.degrees(2 * np.arctan(cam.width / 2 / cam.params[0])) - 60) < 0.1
    sky = _class_id(scene, "sky")
    for name in scene.names[::7]:
        rgb, depth, sem = scene.load_rgb(name), scene.depth(name), scene.semantics(name)
        assert rgb.shape == (240, 320, 3) and depth.shape == sem.shape == (240, 320)
        assert depth.dtype == np.float32 and sem.dtype == np.uint8
        assert np.array_equal(~np.isfinite(depth), sem == sky)
        assert (depth[np.isfinite(depth)] > 0.5).all()
        assert sem.max() < len(names)
    # test poses are never train poses: each test camera is away from every train camera or looks elsewhere
    train = [scene.pose(n) for n in scene.train_names]
    for n in scene.test_names:
        p = scene.pose(n)
        assert min(np.linalg.norm(p.center - q.center) + np.linalg.norm(p.R - q.R) for q in train) > 0.05
    # a walker's camera: about 1.6 m above the ground, moving about a metre between frames
    heights = scene.centers()[:, 2]
    assert 1.4 < heights.min() and heights.max() < 1.8
    seq1 = scene.centers([n for n in scene.train_names if n.startswith("seq1/")])
    steps = np.linalg.norm(np.diff(seq1, axis=0), axis=1)
    assert 0.3 < np.median(steps) < 2.0


# --- GT consistency -------------------------------------------------------------------------------------------------
def test_depth_lands_on_the_mesh_and_reprojects_to_the_same_texture(tiny_scene):
    scene = load_scene(tiny_scene)
    meta = json.loads((tiny_scene / "synth.json").read_text())
    conf = SynthConfig(**meta["config"])
    world = World(conf)
    static_ids = [_class_id(scene, c) for c in STATIC]
    rng = np.random.default_rng(0)
    n_checked = 0
    colour_diffs = []
    for seq in ("seq1", "seq3"):
        names = [n for n in scene.train_names if n.startswith(seq + "/")]
        a, b = names[2], names[3]
        cam = scene.camera(a)
        depth_a, sem_a = scene.depth(a), scene.semantics(a)
        rows, cols = np.nonzero(np.isin(sem_a, static_ids))
        pick = rng.choice(len(rows), size=min(150, len(rows)), replace=False)
        rows, cols = rows[pick], cols[pick]
        uv = np.stack([cols + 0.5, rows + 0.5], axis=1)
        X = unproject(cam, scene.pose(a), uv, depth_a[rows, cols])
        # (1) on the surface of the static mesh
        dist = _surface_distance(world.static.tris, X)
        assert np.quantile(dist, 0.98) < 2e-3 * depth_a[rows, cols].max(), dist.max()
        # (2) seen from the next frame: the same depth where visible, the same texture (exposure removed)
        uv_b, z_b = project(cam, scene.pose(b), X)
        depth_b, sem_b = scene.depth(b), scene.semantics(b)
        ok = np.isfinite(uv_b).all(1) & (uv_b[:, 0] >= 1) & (uv_b[:, 0] < cam.width - 1) & (uv_b[:, 1] >= 1) \
            & (uv_b[:, 1] < cam.height - 1)
        ib, jb = np.floor(uv_b[ok, 1]).astype(int), np.floor(uv_b[ok, 0]).astype(int)
        visible = np.abs(depth_b[ib, jb] - z_b[ok]) < 0.02 * z_b[ok] + 0.05
        assert visible.mean() > 0.5  # most of what frame a sees of the static scene is still there in b
        same = visible & (sem_b[ib, jb] == sem_a[rows[ok], cols[ok]])
        gain_a, gain_b = meta["images"][a]["gain"], meta["images"][b]["gain"]
        rgb_a, rgb_b = scene.load_rgb(a).astype(float) / gain_a, scene.load_rgb(b).astype(float) / gain_b
        ca = rgb_a[rows[ok][same], cols[ok][same]]
        cb = rgb_b[ib[same], jb[same]]
        colour_diffs.append(np.abs(ca - cb).mean(axis=1))
        n_checked += int(same.sum())
    diffs = np.concatenate(colour_diffs)
    assert n_checked > 100
    assert np.median(diffs) < 12, np.median(diffs)


def test_distorted_camera_renders_through_its_model(tmp_path):
    conf = SynthConfig(**{**MICRO.__dict__, "distortion": -0.08, "n_test_seqs": 0})
    out = generate.main(conf, tmp_path / "dist")
    scene = load_scene(out)
    name = scene.train_names[1]
    cam = scene.camera(name)
    assert cam.model.name == "SIMPLE_RADIAL" and cam.params[3] == pytest.approx(-0.08)
    depth = scene.depth(name)
    rows, cols = np.nonzero(np.isfinite(depth) & np.isin(scene.semantics(name), [_class_id(scene, c) for c in STATIC]))
    far = np.argsort(-np.hypot(rows - 36, cols - 48))[:60]  # near the corners, where distortion is largest
    rows, cols = rows[far], cols[far]
    uv = np.stack([cols + 0.5, rows + 0.5], axis=1)
    static = World(conf).static.tris
    X = unproject(cam, scene.pose(name), uv, depth[rows, cols])
    assert np.quantile(_surface_distance(static, X), 0.95) < 0.02
    # the same pixels read through a pinhole model would miss the surface
    import pycolmap

    pin = pycolmap.Camera(model="PINHOLE", width=cam.width, height=cam.height,
                          params=[cam.params[0], cam.params[0], cam.params[1], cam.params[2]])
    X_pin = unproject(pin, scene.pose(name), uv, depth[rows, cols])
    assert np.median(_surface_distance(static, X_pin)) > 0.05


def test_mapped_points_reproject_and_match_the_depth(tiny_scene):
    scene = load_scene(tiny_scene)
    assert scene.num_points3D > 500
    errs, rel = [], []
    for name in scene.train_names:
        uv, xyz, _ids = scene.observations(name)
        uv_p, z = project(scene.camera(name), scene.pose(name), xyz)
        errs.append(np.linalg.norm(uv_p - uv, axis=1))
        depth = scene.depth(name)
        d = depth[np.floor(uv[:, 1]).astype(int), np.floor(uv[:, 0]).astype(int)]
        fin = np.isfinite(d)
        rel.append(np.abs(z[fin] - d[fin]) / d[fin])
    errs, rel = np.concatenate(errs), np.concatenate(rel)
    assert errs.mean() < 0.5 and np.quantile(errs, 0.95) < 1.0, (errs.mean(), np.quantile(errs, 0.95))
    assert np.median(rel) < 0.01  # the SfM points lie on the rendered surfaces
    assert scene.points["track_length"].mean() > 3


def test_points_on_facades_not_on_occluders_or_trees(tiny_scene):
    from pixviz.data.semantics import semantic_shares

    sh = semantic_shares(load_scene(tiny_scene))
    pts, pix = sh["points"], sh["pixels"]
    assert set(sh["classes"]) == set(pts) == set(pix)
    assert sum(pts.values()) == pytest.approx(1) and sum(pix.values()) == pytest.approx(1)
    assert pts["facade"] + pts["repetitive-facade"] > 0.8
    assert pix["facade"] + pix["repetitive-facade"] < 0.45
    assert pts["person"] + pts["car"] < 0.005
    assert pts["tree"] < 0.01
    assert pix["sky"] > 0.1 and pix["ground"] > 0.1 and pix["person"] + pix["car"] > 0.005


def test_info_json_reports_semantic_shares(tiny_scene):
    info = json.loads(run_cli("info", tiny_scene, "--json", check=True).stdout)
    assert (info["n_train"], info["n_test"]) == (40, 12)
    assert info["semantics"]["points"]["facade"] > 0.5


# --- CLI safety -----------------------------------------------------------------------------------------------------
def test_cli_refuses_a_non_empty_out(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    proc = run_cli("synth", out, "--preset", "tiny")
    assert proc.returncode == 2
    assert "--overwrite" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert (out / "notes.txt").read_text() == "keep me" and len(list(out.iterdir())) == 1
    f = tmp_path / "a_file"
    f.write_text("x")
    proc = run_cli("synth", f, "--preset", "tiny")
    assert proc.returncode == 2 and "not a folder" in proc.stderr and f.read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "mine"]
    ro = tmp_path / "read_only"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        proc = run_cli("synth", ro / "new" / "scene", "--preset", "tiny")
        assert proc.returncode == 2 and "read-only" in proc.stderr
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


def test_cli_overwrite_replaces_only_when_complete(tmp_path):
    out = tmp_path / "scene"
    run_cli("synth", out, *MICRO_ARGS, check=True)
    first = _files(out)
    (out / "stale.txt").write_text("old")
    proc = run_cli("synth", out, *MICRO_ARGS, "--seed", "3", "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert not (out / "stale.txt").exists()
    assert json.loads((out / "synth.json").read_text())["config"]["seed"] == 3
    assert _files(out)["images/seq1/frame00000.png"] != first["images/seq1/frame00000.png"]
    assert [p.name for p in tmp_path.iterdir()] == ["scene"]  # no temporary or old folders left
    proc = run_cli("synth", out, *MICRO_ARGS, "--width", "0", "--overwrite")
    assert proc.returncode == 2 and "too small" in proc.stderr and "Traceback" not in proc.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["scene"]


def test_a_failing_run_leaves_the_old_scene_alone(tmp_path, monkeypatch):
    out = generate.main(MICRO, tmp_path / "scene")
    before = _files(out)
    calls = {"n": 0}
    real = generate._write_png

    def fail_later(path, img):
        calls["n"] += 1
        if calls["n"] > 4:
            raise OSError("disk full (simulated)")
        real(path, img)

    monkeypatch.setattr(generate, "_write_png", fail_later)
    with pytest.raises(OSError, match="simulated"):
        generate.main(SynthConfig(**{**MICRO.__dict__, "seed": 5}), out, overwrite=True)
    assert _files(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["scene"]


def _nearest_train_view(seqs) -> tuple[np.ndarray, np.ndarray]:
    """Per test pose: distance to the nearest train camera centre, and the view angle to the train view nearest
    in (distance + 0.1 m per degree)."""
    train = [p for s in seqs if s.split == "train" for p in s.poses]
    C = np.array([p.center for p in train])
    F = np.array([p.R[2] for p in train])
    dist, angle = [], []
    for p in (p for s in seqs if s.split == "test" for p in s.poses):
        d = np.linalg.norm(C - p.center, axis=1)
        a = np.degrees(np.arccos(np.clip(F @ p.R[2], -1, 1)))
        k = np.argmin(d + 0.1 * a)
        dist.append(d.min())
        angle.append(a[k])
    return np.array(dist), np.array(angle)


def test_test_walks_follow_the_train_walks_without_repeating_them():
    """'follow' (the default) re-walks train walks a little aside, like Cambridge Landmarks' test sequences;
    'free' wanders off (the old default, whose views a small network could not localize)."""
    from pixviz.synth.cameras import sequences

    conf = preset("default")
    assert conf.test_walks == "follow"
    seqs = sequences(conf)
    assert [len(s.poses) for s in seqs if s.split == "test"] == [conf.test_per_seq] * conf.n_test_seqs
    dist, angle = _nearest_train_view(seqs)
    assert dist.max() <= conf.test_offset + conf.step  # never further aside than the offset (+ one step)
    assert dist.min() > 0.01 and np.median(dist) > 0.2  # and never on a train pose
    assert np.median(angle) < 15
    free_dist, free_angle = _nearest_train_view(sequences(preset("default", test_walks="free")))
    assert np.median(free_dist + 0.1 * free_angle) > 2 * np.median(dist + 0.1 * angle)


def test_demo_scene_cache_is_reused_only_when_made_with_the_current_settings(tiny_scene, tmp_path, monkeypatch,
                                                                               capsys):
    import shutil

    from pixviz.runs import defaults

    monkeypatch.setenv("PIXVIZ_HOME", str(tmp_path))
    cached = defaults.scene_dir("tiny", 0)
    shutil.copytree(tiny_scene, cached, symlinks=True)
    calls = []
    monkeypatch.setattr(generate, "main", lambda conf, out, overwrite=False, **_kw: calls.append((conf, out, overwrite))
                        or out)
    assert defaults.ensure_scene("tiny") == cached and calls == []  # the tiny scene's settings: reused
    meta = json.loads((cached / generate.META_FILE).read_text())
    del meta["config"]["test_walks"]  # as an older pixviz wrote it
    meta["config"]["test_offset"] = 1.0
    (cached / generate.META_FILE).write_text(json.dumps(meta))
    assert defaults.ensure_scene("tiny") == cached
    assert calls == [(preset("tiny", seed=0), cached, True)]
    assert "other settings (test_offset, test_walks)" in capsys.readouterr().out
