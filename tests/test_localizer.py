"""The localizer on oracle predictions (exact scene coordinates), results files and evaluation."""

import dataclasses
import json
import os
import re

import numpy as np
import pycolmap
import pytest

from pixviz.core import strategies
from pixviz.core.localizer import localize_prediction
from pixviz.core.pnp import PnPConfig, solve
from pixviz.core.prediction import Prediction
from pixviz.core.result import QueryGT
from pixviz.core.selection import SelectConfig
from pixviz.data.geometry import Pose, unproject
from pixviz.runs.metrics import summarize
from pixviz.runs.results import read_results, write_results
from pixviz.util.errors import PixvizError

from .helpers import run_cli

CAM = pycolmap.Camera(model="SIMPLE_RADIAL", width=320, height=240, params=[280, 160, 120, -0.05])
STRIDE = 8


def oracle(pose, *, noise=0.0, outliers=0.0, seed=0, heat=None):
    """Predictions of a perfect network looking at a wavy wall, at stride 8 (optionally corrupted)."""
    rng = np.random.default_rng(seed)
    h, w = CAM.height // STRIDE, CAM.width // STRIDE
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    uv = np.stack([(jj + 0.5) * STRIDE, (ii + 0.5) * STRIDE], -1).astype(np.float64)
    depth = 6 + np.sin(uv[..., 0] / 40) + 0.5 * np.cos(uv[..., 1] / 30)
    xyz = unproject(CAM, pose, uv.reshape(-1, 2), depth.ravel()).reshape(h, w, 3)
    xyz += rng.normal(0, noise, xyz.shape)
    bad = rng.random((h, w)) < outliers
    xyz[bad] += rng.normal(0, 2.0, (bad.sum(), 3))
    if heat is None:
        heat = rng.random((h, w)).astype(np.float32)
    return Prediction(heat, xyz.astype(np.float32), uv, network_ms=1.0), bad


POSE = Pose.look_at([1.0, -0.5, 0.2], [0.0, 0.0, 6.0], up=(0, -1, 0))


@pytest.mark.parametrize("strategy", ["pixselect", "high", "low", "dense", "random"])
def test_oracle_prediction_recovers_pose(strategy):
    pred, _ = oracle(POSE, noise=0.005, outliers=0.3)
    sel = SelectConfig(strategy=strategy, threshold=0.3, nms=1, max_kps=200, low_band=0.2)
    res = localize_prediction(pred, CAM, sel, PnPConfig(), name="q", gt=QueryGT(pose=POSE))
    assert res.ok, res.status
    assert res.t_err < 0.05 and res.r_err_deg < 0.5
    assert res.n_keypoints == len(res.uv_N2) == len(res.xyz_N3) and 0.5 < res.inlier_ratio < 0.85
    assert set(res.timings) == {"network", "select", "pnp", "total"}
    row = res.to_json()
    json.dumps(row, allow_nan=False)
    assert row["status"] == "ok" and len(row["pose"]["qvec"]) == 4 and row["select"]["strategy"] == strategy


def test_a_ransac_threshold_of_0_is_the_strategys_own():
    """The default threshold (0) is 16 px for network cells and 4 px for matched keypoints, and it is the one PnP
    runs with and the result records; a threshold given is kept; :func:`solve` refuses an unfilled 0."""
    pred, _ = oracle(POSE, noise=0.15)  # about 7 px of noise at 6 m (focal 280)
    sel = SelectConfig(strategy="dense")
    auto = localize_prediction(pred, CAM, sel, PnPConfig(), gt=QueryGT(pose=POSE))
    given = localize_prediction(pred, CAM, sel, PnPConfig(reproj_threshold=4.0), gt=QueryGT(pose=POSE))
    assert auto.pnp.reproj_threshold == strategies.CELL_PX == 16.0 and given.pnp.reproj_threshold == 4.0
    assert auto.to_json()["pnp"]["reproj_threshold"] == 16.0 and auto.pnp.backend == "poselib"
    assert auto.inlier_ratio > given.inlier_ratio + 0.3  # the 16 px reached the solver
    for name, px in (("sift", 4.0), ("guided", 4.0), ("xfeat", 4.0), ("pixselect", 16.0), ("xfeat_rel", 16.0)):
        assert strategies.pnp_for(name, PnPConfig()).reproj_threshold == px, name
    assert strategies.pnp_for("sift", PnPConfig(reproj_threshold=7.0)).reproj_threshold == 7.0
    with pytest.raises(ValueError, match="strategy's own"):
        solve(pred.uv_hw2.reshape(-1, 2), pred.coords_hw3.reshape(-1, 3), CAM, PnPConfig())


def test_nothing_passes_threshold_is_a_failed_result():
    pred, _ = oracle(POSE, heat=np.full((30, 40), 0.2, np.float32))
    res = localize_prediction(pred, CAM, SelectConfig(threshold=0.9), PnPConfig(), name="q", gt=QueryGT(pose=POSE))
    assert res.status == "failed: too few keypoints" and res.pose is None and res.t_err == float("inf")
    assert res.to_json()["t_err"] is None


def test_non_finite_output_is_a_failed_result():
    pred, _ = oracle(POSE)
    pred.coords_hw3[:] = np.nan
    res = localize_prediction(pred, CAM, SelectConfig(threshold=0.0), PnPConfig(), gt=QueryGT(pose=POSE))
    assert res.status == "failed: non-finite output"


def test_diagnostics_against_gt_depth_and_classes():
    pred, _ = oracle(POSE, noise=0.0)
    H, W = CAM.height, CAM.width
    # GT depth rendered from the same wall at full resolution (pixel centres at +0.5)
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    depth = (6 + np.sin(jj / 40) + 0.5 * np.cos(ii / 30)).astype(np.float32)
    depth[:, : W // 4] = np.inf  # "sky" on the left quarter
    sem = np.ones((H, W), np.uint8)
    sem[:, : W // 4] = 0
    # dark where every channel is: the left quarter black, the next quarter bright in one channel only
    rgb = np.full((H, W, 3), 200, np.uint8)
    rgb[:, : W // 4] = 10
    rgb[:, W // 4 : W // 2] = (10, 10, 200)
    gt = QueryGT(pose=POSE, depth_HW=depth, semantics_HW=sem, class_names={0: "sky", 1: "facade"}, rgb_HW3=rgb)
    res = localize_prediction(pred, CAM, SelectConfig(strategy="dense"), PnPConfig(), gt=gt)
    d = res.diagnostics
    assert d["median_3d_err"] < 0.02  # agrees with GT depth (read at the nearest pixel, half a pixel off)
    assert d["class_share"]["sky"] == pytest.approx(0.25, abs=0.03) and d["share_unreliable"] == d["class_share"]["sky"]
    assert d["share_no_depth"] == pytest.approx(0.25, abs=0.03)
    assert d["share_dark_image"] == 0.25 and d["share_dark"] == pytest.approx(0.25, abs=0.03)


def _rows():
    ok = {"name": "a", "status": "ok", "pose": {"qvec": [1, 0, 0, 0], "tvec": [0, 0, 0]}, "t_err": 0.03,
          "r_err_deg": 1.0, "n_keypoints": 200, "n_inliers": 150, "inlier_ratio": 0.75,
          "timings": {"network": 10.0, "select": 1.0, "pnp": 2.0, "total": 13.0}, "scene_extent": 10.0}
    ok2 = {**ok, "name": "b", "t_err": 0.2, "r_err_deg": 3.0}
    failed = {**ok, "name": "c", "status": "failed: too few keypoints", "pose": None, "t_err": None,
              "r_err_deg": None, "n_inliers": 0, "inlier_ratio": 0.0}
    return [ok, ok2, failed]


def test_eval_counts_failures_as_infinite():
    s = summarize(_rows())
    assert s["n_queries"] == 3 and s["n_failed"] == 1 and s["failures"] == {"failed: too few keypoints": 1}
    assert s["median_t_err"] == pytest.approx(0.2)  # the failure is the largest error, not dropped
    assert s["recall"]["5cm_5deg"] == pytest.approx(1 / 3) and s["recall"]["25cm_2deg"] == pytest.approx(1 / 3)
    assert s["recall"]["50cm_5deg"] == pytest.approx(2 / 3)
    assert s["recall_relative"]["1pct_5deg"] == pytest.approx(1 / 3)  # 0.03 <= 0.1 but 0.2 > 0.1
    assert s["median_ms"]["pnp"] == 2.0 and s["median_inlier_ratio"] == 0.75
    assert summarize(_rows()[2:])["median_t_err"] == float("inf")


def test_compare_table_names_where_keypoints_fall():
    from pixviz.runs.comparison import format_table

    def table(**extra):
        rows = [{**r, **extra} for r in _rows()]
        strategies = {"pixselect": {**summarize(rows), "median_pnp_ms": 2.0}}
        return format_table({"scene": "s", "n_test": 3, "strategies": strategies}).splitlines()

    # real images (no semantics): the share on near-black pixels, against the image's
    dark = table(share_dark=0.1, share_dark_image=0.6)
    assert dark[1].split()[-1] == "kps" and "dark" in dark[1] and dark[3].split()[-1] == "10.0%"
    assert "60.0%" in dark[-1]
    # synthetic: the share on sky/tree/person/car and the keypoints' 3D error against GT depth
    sem = table(share_unreliable=0.05, share_unreliable_image=0.3, share_dark=0.0, share_dark_image=0.0,
                median_3d_err=0.25)
    assert "bad-class" in sem[1] and "kp 3D err" in sem[1]
    assert sem[3].split()[-2:] == ["0.25", "5.0%"] and "30.0%" in sem[-1]


def test_compare_table_gives_each_query_time_and_its_share_of_sifts():
    from pixviz.runs.comparison import format_table

    def summary(total_ms):
        rows = [{**r, "timings": {**r["timings"], "total": t}} for r, t in zip(_rows(), total_ms)]
        return {**summarize(rows), "median_pnp_ms": 2.0}

    def cells(text):  # the columns are two spaces apart; a header's names have one inside
        return [re.split(r"\s{2,}", line.strip()) for line in text.splitlines()[1:]]

    header, _, sift, guided = cells(format_table({"scene": "s", "n_test": 3, "strategies": {
        "sift": summary([400.0, 420.0, 500.0]), "guided": summary([80.0, 84.0, 90.0])}}))
    col = header.index("ms/query")
    assert header[col + 1] == "of sift"
    assert sift[col:col + 2] == ["420", "1.00x"]  # the median query, not the mean
    assert guided[col:col + 2] == ["84", "0.20x"]
    header, _, alone = cells(format_table({"scene": "s", "n_test": 3, "strategies": {
        "guided": summary([80.0, 84.0, 90.0])}}))
    assert "of sift" not in header and alone[header.index("ms/query")] == "84"  # without sift, the time alone


def test_paired_claim_tells_a_real_ordering_from_noise():
    from pixviz.runs.comparison import format_table, paired_claim

    rng = np.random.default_rng(1)
    t_b = rng.lognormal(0.0, 1.0, 60)
    better = paired_claim(0.5 * t_b, t_b)  # a halves every error
    assert better["verdict"] == "a better" and better["share_a_better"] == 1.0
    assert better["diff_ci95"][0] < better["median_a"] - better["median_b"] < better["diff_ci95"][1] < 0
    noise = paired_claim(t_b * rng.lognormal(0.0, 0.3, 60), t_b)  # a differs by per-query noise only
    assert noise["verdict"] == "no difference" and noise["diff_ci95"][0] < 0 < noise["diff_ci95"][1]
    assert paired_claim(t_b, 0.5 * t_b)["verdict"] == "b better"
    failed = np.full(60, np.inf)
    assert paired_claim(t_b, failed)["verdict"] == "undetermined"
    with pytest.raises(ValueError):
        paired_claim(t_b, t_b[:10])
    rows = _rows()
    text = format_table({"scene": "s", "n_test": 3, "strategies": {"high": {**summarize(rows), "median_pnp_ms": 1.0}},
                         "claims": [{"a": "high", "b": "low", **better}]})
    assert text.splitlines()[-1].startswith("high vs low:") and text.endswith("high better")


def test_results_round_trip_and_cli_eval(tmp_path):
    write_results(tmp_path, _rows())
    assert read_results(tmp_path) == _rows()
    poses = (tmp_path / "poses.txt").read_text().splitlines()
    assert [p.split()[0] for p in poses] == ["a", "b"] and len(poses[0].split()) == 8
    out = json.loads(run_cli("eval", tmp_path, "--json", check=True).stdout)
    assert {"n_queries", "median_t_err", "median_r_err_deg", "recall", "median_n_keypoints",
            "median_inlier_ratio", "median_ms"} <= out.keys()
    assert set(out["recall"]) == {"5cm_5deg", "10cm_5deg", "25cm_2deg", "50cm_5deg"}
    assert "recall" in run_cli("eval", tmp_path, check=True).stdout


def test_results_written_before_the_field_renames_read_with_the_new_spelling(tmp_path):
    row = {**_rows()[0], "select": {"select": "dense", "threshold": 0.5}, "pnp": {"pnp": "poselib", "iterations": 9}}
    (tmp_path / "results.jsonl").write_text(json.dumps(row) + "\n")
    (got,) = read_results(tmp_path)
    assert got["select"] == {"strategy": "dense", "threshold": 0.5}
    assert got["pnp"] == {"backend": "poselib", "iterations": 9}
    new = {**_rows()[0], "select": {"strategy": "high"}, "pnp": {"backend": "opencv"}}
    (tmp_path / "results.jsonl").write_text(json.dumps(new) + "\n")
    assert read_results(tmp_path) == [new]


def test_malformed_results_name_file_and_line(tmp_path):
    (tmp_path / "results.jsonl").write_text(json.dumps(_rows()[0]) + "\n{not json\n")
    with pytest.raises(PixvizError) as e:
        read_results(tmp_path)
    assert e.value.line == 2
    proc = run_cli("eval", tmp_path)
    assert proc.returncode == 2 and "results.jsonl:2:" in proc.stderr and "Traceback" not in proc.stderr


def test_interrupted_results_write_keeps_the_old_files(tmp_path, monkeypatch):
    write_results(tmp_path, _rows())
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    import os

    real_replace = os.replace

    def interrupted(src, dst):  # the process "dies" just before the rename
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_results(tmp_path, _rows()[:1])
    monkeypatch.setattr(os, "replace", real_replace)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # old files whole, no temp left


def test_cli_compare_json_has_a_row_per_strategy_and_the_paired_claims(tiny_scene, tiny_ckpt, tmp_path):
    from pixviz.runs.comparison import paired_claim

    out = json.loads(run_cli("compare", tiny_scene, tiny_ckpt, "--sets", "pixselect,high,low,dense", "--threshold",
                             "0", "--json", "--out", tmp_path, check=True).stdout)
    assert list(out["strategies"]) == ["pixselect", "high", "low", "dense"] and out["n_test"] == 12
    claims = {(c["a"], c["b"]): c for c in out["claims"]}
    assert list(claims) == [("high", "low"), ("pixselect", "dense")]
    for c in out["claims"]:
        assert c["median_a"] == out["strategies"][c["a"]]["median_t_err"]
    # The untrained net's heatmap starts at 0.5 +- 0.02 (network.py's init, unseeded): no cell scores above high's
    # 0.7, so every `high` query fails (too few keypoints, infinite error): high vs low cannot be decided.
    assert out["strategies"]["high"]["n_ok"] == 0 and out["strategies"]["high"]["median_t_err"] == np.inf
    assert claims[("high", "low")]["verdict"] == "undetermined"
    # pixselect vs dense: the verdict of the paired bootstrap on the per-query errors the run wrote.
    t_err = {s: np.array([r["t_err"] if r["status"] == "ok" else np.inf for r in read_results(tmp_path / s)])
             for s in ("pixselect", "dense")}
    expected = {"a": "pixselect", "b": "dense", **paired_claim(t_err["pixselect"], t_err["dense"])}
    assert json.dumps(claims[("pixselect", "dense")]) == json.dumps(expected)  # as JSON: NaN where undetermined
    table = run_cli("compare", tiny_scene, tiny_ckpt, "--sets", "pixselect,dense", check=True).stdout
    assert "pixselect vs dense: median t" in table and "high vs low" not in table  # only the pairs compared


def test_compare_runs_each_query_through_every_set_before_the_next(tiny_scene, tiny_ckpt, monkeypatch):
    """So that a machine whose speed drifts moves every set's times alike (their shares of `sift`'s time)."""
    from pixviz.core.localizer import Localizer
    from pixviz.data.scene import load_scene
    from pixviz.runs import comparison
    from pixviz.runs.localize_split import LocalizeConfig

    calls, localize = [], Localizer.localize

    def recorded(self, name, sel, pnp):
        calls.append((name, sel.strategy))
        return localize(self, name, sel, pnp)

    monkeypatch.setattr(Localizer, "localize", recorded)
    out = comparison.main(LocalizeConfig(device="cpu"), tiny_scene, tiny_ckpt, sets=["pixselect", "dense"])
    names = load_scene(tiny_scene).test_names
    assert calls == [(n, s) for n in names for s in ("pixselect", "dense")]
    assert [out["strategies"][s]["n_queries"] for s in ("pixselect", "dense")] == [len(names)] * 2


def test_cpu_forwards_follow_the_cores_other_processes_leave(tiny_scene, monkeypatch):
    """Beside a busy core, two torch threads ran the default network 2.6x slower than one (README, the demo's
    table): the localizer re-chooses the thread count from the ThreadTuner every THREADS_EVERY forwards."""
    import torch

    from pixviz.core import localizer as localizer_mod
    from pixviz.core.network import build_model
    from pixviz.data.scene import load_scene
    from pixviz.util.cpu_threads import ThreadTuner

    scene = load_scene(tiny_scene)
    calls = []
    monkeypatch.setattr(ThreadTuner, "choose", lambda self: calls.append(1) or 1)
    set_to = []
    monkeypatch.setattr(torch, "set_num_threads", lambda n: set_to.append(n))
    monkeypatch.setattr(localizer_mod, "THREADS_EVERY", 3)
    loc = localizer_mod.Localizer(scene, build_model("tiny", np.zeros(3), 1.0), device="cpu")
    for name in scene.names[:8]:
        loc.prediction(name)
    loc.prediction(scene.names[0])  # cached: no forward, no choice
    assert set_to == [1, 1, 1] and len(calls) == 3  # forwards 1, 4 and 7
    untuned = localizer_mod.Localizer(scene, build_model("tiny", np.zeros(3), 1.0), device="cpu", tune_threads=False)
    for name in scene.names[:4]:
        untuned.prediction(name)
    assert set_to == [1, 1, 1]


def test_a_localizer_leaves_numpy_one_blas_thread(tiny_scene):
    """numpy's spinning OpenBLAS threads slowed the torch forward after a product 2-3x (pixviz.util.cpu_threads).
    In a fresh process (no thread limits in its environment): more than one BLAS thread before, one after."""
    import subprocess
    import sys

    code = ("import json, sys; from threadpoolctl import threadpool_info as info\n"
            "from pixviz.core.localizer import Localizer; from pixviz.data.scene import load_scene\n"
            "blas = lambda: [p['num_threads'] for p in info() if p['user_api'] == 'blas']\n"
            "before = blas(); Localizer(load_scene(sys.argv[1]), model=None)\n"
            "print(json.dumps([before, blas()]))")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code, str(tiny_scene)], capture_output=True, text=True, env=env,
                         check=True).stdout
    before, after = json.loads(out.splitlines()[-1])
    if (os.cpu_count() or 1) < 2:
        pytest.skip("one core: BLAS runs one thread anyway")
    assert before and max(before) > 1  # the baseline: numpy would use several
    assert after and all(n == 1 for n in after)

@pytest.mark.parametrize("change,message", [
    ({"t_err": "far"}, "t_err must be a number >= 0 or null"),
    ({"t_err": -1.0}, "t_err must be"),
    ({"n_keypoints": 2.5}, "n_keypoints must be a count"),
    ({"n_inliers": True}, "n_inliers must be a count"),
    ({"inlier_ratio": 7}, "inlier_ratio must be a number in"),
    ({"timings": {"pnp": "slow"}}, "timings must be an object of numbers"),
    ({"pose": {"qvec": [1, 0, 0], "tvec": [0, 0, 0]}}, "pose must be null or"),
    ({"name": ""}, "name must be a non-empty string"),
    ({"status": "ok", "t_err": None}, "an ok result needs its t_err"),
])
def test_result_rows_with_wrong_types_name_file_and_line(tmp_path, change, message):
    """What eval and the viewer read: a row whose fields have the wrong type or range is refused at its line
    (eval's medians would raise a TypeError, or quietly count a string)."""
    good = _rows()[0]
    (tmp_path / "results.jsonl").write_text(json.dumps(good) + "\n" + json.dumps({**good, **change}) + "\n")
    with pytest.raises(PixvizError, match=message) as e:
        read_results(tmp_path)
    assert e.value.line == 2 and "\n" not in str(e.value)


@pytest.fixture(scope="module")
def wall(tmp_path_factory):
    from pixviz.viewer.oracle import make_wall_scene

    return make_wall_scene(tmp_path_factory.mktemp("wall"))


def test_a_localizer_keeps_each_result_by_image_and_settings(wall, monkeypatch):
    """The demo's comparison and recording ask for the localize stage's results again: computed once, kept per
    settings, forgotten on request; an error's failed result is not kept (the next call tries again)."""
    from pixviz.core import localizer
    from pixviz.viewer.oracle import OracleLocalizer

    calls = []
    real = localizer.localize_prediction
    monkeypatch.setattr(localizer, "localize_prediction", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    loc = OracleLocalizer(wall, noise=0.01)
    name, sel, pnp = wall.test_names[0], SelectConfig(), PnPConfig()
    first = loc.localize(name, sel, pnp)
    assert first.ok and loc.localize(name, sel, pnp) is first and loc.cached(name, sel, pnp) is first
    assert len(calls) == 1
    other = loc.localize(name, dataclasses.replace(sel, threshold=0.3), pnp)
    assert len(calls) == 2 and other is not first and other.select.threshold == 0.3
    loc.forget(name, sel, pnp)
    again = loc.localize(name, sel, pnp)
    assert len(calls) == 3 and again is not first and again.t_err == first.t_err
    loc.clear_caches()
    assert loc.cached(name, sel, pnp) is None
    monkeypatch.setattr(localizer, "localize_prediction", lambda *a, **k: 1 / 0)
    failed = loc.localize(name, sel, pnp)
    assert failed.status.startswith("failed: ZeroDivisionError") and loc.cached(name, sel, pnp) is None
