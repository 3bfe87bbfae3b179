"""The analysis scripts in examples/ whose figures the README quotes: on oracle network outputs (the wall scene of
pixviz/viewer/oracle.py), where the answer is known by construction, they give it; and as written (tiny scene,
untrained net) they run and print what holds whatever the network."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from tests.helpers import ROOT


def _example(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(script: str, *args) -> str:
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / script), *map(str, args)], capture_output=True,
                          text=True, env={**os.environ, "PIXVIZ_PROGRESS": "0"}, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.fixture(scope="module")
def wall(tmp_path_factory):
    """The wall scene: 4 test views, 400 SfM points (a fifth of a view's output cells hold one)."""
    from pixviz.viewer.oracle import make_wall_scene

    return make_wall_scene(tmp_path_factory.mktemp("wall"), n_train=3, n_test=4, n_points=400)


@pytest.fixture(scope="module")
def oracle(wall):
    """An oracle localizer: GT coordinates + 1 cm noise, 30% outliers (1.5 m off) whose heatmap lies in [0, 0.55)
    while the good cells' lies in [0.45, 1]; no hard query."""
    from pixviz.viewer.oracle import OracleLocalizer

    return OracleLocalizer(wall, hard=[])


def sfm_oracle(scene):
    """An oracle whose only good cells are those holding a visible SfM point (GT + 1 cm); every other cell is an
    outlier (1.5 m off). The cells are found here from the points' GT projections and the oracle's stride."""
    from pixviz.data.geometry import project
    from pixviz.viewer.oracle import STRIDE, OracleLocalizer

    class SfmOracle(OracleLocalizer):
        def _oracle_prediction(self, name):
            pred = super()._oracle_prediction(name)
            depth = self.scene.depth(name)
            uv, z = project(self.scene.camera(name), self.scene.pose(name), self.scene.points["xyz"])
            H, W = depth.shape
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H) & (z > 0)
            uv, z = uv[inside].astype(int), z[inside]
            seen = np.abs(depth[uv[:, 1], uv[:, 0]] - z) < 0.03 * z
            h, w = pred.heatmap_hw.shape
            good = np.zeros(h * w, bool)
            good[uv[seen, 1] // STRIDE * w + uv[seen, 0] // STRIDE] = True
            rng = np.random.default_rng(self.scene.names.index(name))
            xyz = pred.coords_hw3.reshape(-1, 3)
            xyz[~good] += rng.normal(0, 1.5, ((~good).sum(), 3)).astype(np.float32)
            return pred

    return SfmOracle(scene, outliers=0.0, hard=[])


def test_oracle_selection_on_oracle_outputs(wall):
    # Measured: SfM cells (a fifth of the cells): median t 0.008 m, coordinate error 0.023 m; best 200: 0.013 m,
    # 0.020 m; dense (four cells in five outliers): coordinate error 1.85 m (RANSAC still finds the pose).
    stats = _example("oracle_selection").oracle_selection(wall, sfm_oracle(wall), wall.test_names)
    assert list(stats) == ["SfM cells", "best 200", "dense"]
    for key in ("SfM cells", "best 200"):
        assert len(stats[key]["t_err"]) == 4 and max(stats[key]["t_err"]) < 0.05, (key, stats[key])  # wall 6 m away
    c_err = {k: float(np.median(s["c_err"])) for k, s in stats.items()}
    assert c_err["best 200"] < 0.03 and c_err["SfM cells"] < 0.03 and c_err["dense"] > 1.0, c_err


def test_score_vs_error_on_oracle_outputs(wall, oracle):
    # Measured: Spearman -0.59; high 0.023 m, low 1.5 m; bands below 0.4: 2.3 m, from 0.6 up: 0.023 m.
    scene, loc = wall, oracle
    stats = _example("score_vs_error").score_vs_error(scene, loc, scene.test_names)
    assert stats["n_images"] == 4
    assert stats["rho"] < -0.4, stats  # a high score means a small error, by construction
    assert stats["err_high"] < 0.05 and stats["err_low"] > 0.5, stats
    bands = {(lo, hi): (n, m) for lo, hi, n, m in stats["bands"]}
    assert all(bands[b][1] > 1.0 for b in ((0.0, 0.2), (0.2, 0.4))), bands  # outliers only
    assert all(bands[b][1] < 0.05 for b in ((0.6, 0.7), (0.7, 0.8), (0.8, 1.0))), bands  # good cells only
    with_depth = sum(np.isfinite(loc.ground_truth(n).depth_HW[
        loc.prediction(n).uv_hw2[..., 1].astype(int), loc.prediction(n).uv_hw2[..., 0].astype(int)]).sum()
        for n in scene.test_names)
    assert sum(n for n, _ in bands.values()) == with_depth  # every cell with a GT depth in exactly one band


def test_oracle_selection_as_written(tiny_scene, tiny_ckpt):
    out = _run("oracle_selection.py", tiny_scene, tiny_ckpt, "--every", "6")
    rows = re.findall(r"^(SfM cells|best 200|dense)\s*: median t (\S+), median coordinate error of the cells (\S+) "
                      r"\((\d+) images\)$", out, re.M)
    assert [r[0] for r in rows] == ["SfM cells", "best 200", "dense"], out
    assert all(int(r[3]) == 2 for r in rows)  # 12 test images, every 6th
    # The script prints what the function gives for the same checkpoint and images (the function itself is checked
    # on the oracle above, where the three sets differ; the tiny network's images have fewer than 200 cells).
    from pixviz.core.checkpoint import load_checkpoint
    from pixviz.core.localizer import Localizer
    from pixviz.data.scene import load_scene

    example, scene = _example("oracle_selection"), load_scene(tiny_scene)
    model, _ = load_checkpoint(tiny_ckpt, scene=scene)
    assert out.strip() == example.report(example.oracle_selection(scene, Localizer(scene, model),
                                                                  scene.test_names[::6])), out


def test_score_vs_error_as_written(tiny_scene, tiny_ckpt):
    from pixviz.core.checkpoint import load_checkpoint
    from pixviz.core.localizer import Localizer
    from pixviz.data.scene import load_scene

    out = _run("score_vs_error.py", tiny_scene, tiny_ckpt, "--every", "6")
    assert out.startswith("2 images\n")
    assert re.search(r"Spearman\(score, coordinate error\), median over images: -?\d\.\d{3}$", out, re.M), out
    counts = [int(c) for c in re.findall(r"^score \[.*[)\]]: +(\d+) cells", out, re.M)]
    # Every output cell with a GT depth falls in exactly one band, whatever its score.
    scene = load_scene(tiny_scene)
    loc = Localizer(scene, load_checkpoint(tiny_ckpt, scene=scene)[0])
    uv = {n: loc.prediction(n).uv_hw2.astype(int) for n in scene.test_names[::6]}
    with_depth = sum(int(np.isfinite(scene.depth(n)[p[..., 1], p[..., 0]]).sum()) for n, p in uv.items())
    assert len(counts) == 6 and sum(counts) == with_depth > 0, (counts, with_depth)


def test_hd_queries_renders_the_test_views_again_at_another_size(tiny_scene, tmp_path):
    """At the scene's own size the re-rendered queries are its images pixel for pixel (same poses, same noise); at
    twice the size they keep the field of view, and a checkpoint of the scene still fits (same train images)."""
    from PIL import Image

    from pixviz.data.scene import load_scene

    scene = load_scene(tiny_scene)
    cam = scene.camera(scene.test_names[0])
    same = tmp_path / "same"
    _run("hd_queries.py", tiny_scene, same, "--width", cam.width, "--height", cam.height, "--every", 6)
    again = load_scene(same)
    assert again.test_names == scene.test_names[::6] and len(again.test_names) >= 2
    for n in again.test_names:
        assert np.array_equal(np.asarray(Image.open(same / "images" / n)), np.asarray(Image.open(tiny_scene / "images" / n)))
    big = tmp_path / "big"
    out = _run("hd_queries.py", tiny_scene, big, "--width", 2 * cam.width, "--height", 2 * cam.height, "--every", 6)
    hd = load_scene(big)
    assert f"{len(hd.test_names)} queries at {2 * cam.width} x {2 * cam.height}" in out
    q = hd.camera(hd.test_names[0])
    assert (q.width, q.height) == (2 * cam.width, 2 * cam.height) and np.isclose(q.focal_length_x, 2 * cam.focal_length_x)
    assert np.asarray(Image.open(big / "images" / hd.test_names[0])).shape[:2] == (2 * cam.height, 2 * cam.width)
    assert hd.fingerprint() == scene.fingerprint() and hd.camera(hd.train_names[0]).width == cam.width


def test_error_anatomy_finds_coherent_errors(wall):
    """Errors smooth over a few cells (noise blurred over 2 cells) correlate between neighbours and not far apart."""
    import cv2

    from pixviz.viewer.oracle import OracleLocalizer

    class SmoothOracle(OracleLocalizer):
        def _oracle_prediction(self, name):
            pred = super()._oracle_prediction(name)
            h, w = pred.heatmap_hw.shape
            field = np.random.default_rng(self.scene.names.index(name)).normal(0, 1, (h, w, 3)).astype(np.float32)
            field = cv2.GaussianBlur(field, (0, 0), 2.0)
            pred.coords_hw3[:] += 0.1 * field / field.std()
            return pred

    stats = _example("error_anatomy").error_anatomy(wall, SmoothOracle(wall, outliers=0.0, hard=[]), wall.test_names)
    corr = stats["corr"]
    assert corr[0] > 0.5 and corr[12] < 0.2 and corr[0] > corr[3] > corr[12], corr
    # the same offsets shuffled among the cells average out (measured: 0.26 m -> 0.08 m, pixselect 0.25 m)
    t = {k: float(np.median(v)) for k, v in stats["t_err"].items()}
    assert t["lateral shuffled"] < 0.5 * t["lateral"], t


def test_error_anatomy_on_oracle_outputs(wall, oracle):
    # Measured: pixselect 0.0125 m, both oracles 0.0098; 90% facade (0.023 m), 6% sky (no depth), 4% car; along the
    # ray 0.008, across 0.020 m, reprojected 0.54 px from the cells (GT + 1 cm noise at 6 m, focal 250 px).
    stats = _example("error_anatomy").error_anatomy(wall, oracle, wall.test_names)
    t = {k: float(np.median(v)) for k, v in stats["t_err"].items()}
    assert list(t) == ["pixselect", "oracle", "oracle in top 1000", "lateral", "lateral shuffled"]
    assert all(len(v) == 4 for v in stats["t_err"].values())
    # independent noise: no correlation between two cells' offsets at any distance (measured |r| <= 0.04)
    assert all(abs(r) < 0.15 for r in stats["corr"].values()), stats["corr"]
    assert t["lateral"] < 0.05 and t["lateral shuffled"] < 0.05, t
    assert t["pixselect"] < 0.05 and t["oracle"] <= t["pixselect"] + 1e-3, t
    shares = {k: s for k, (s, _) in stats["classes"].items()}
    assert abs(sum(shares.values()) - 1) < 1e-9 and set(shares) == {"sky", "facade", "car"}, shares
    assert stats["classes"]["facade"][1] < 0.05, stats["classes"]  # GT + 1 cm where the heatmap is high
    assert 0 < stats["along"] < 0.03 and 0 < stats["across"] < 0.03 and stats["offset_px"] < 2, stats
