"""Rerun recordings of localization and training: contents read back, layouts, the CLI, and a real browser.

Results come from oracle predictions (exact scene coordinates of a wavy surface seen by each GT camera, with a
share of outliers), so no trained network is needed. The browser test drives Debian's chromium with Playwright
against a web viewer bound to 127.0.0.1 and checks that the 3D view is drawn.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pycolmap
import pytest
import rerun as rr  # noqa: E402  (a required dependency: a broken install must fail, not skip)
import rerun.blueprint as rrb  # noqa: E402

from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig
from pixviz.core.prediction import Prediction
from pixviz.core.selection import SelectConfig
from pixviz.data.geometry import unproject
from pixviz.data.scene import load_scene
from pixviz.rerun_log import LAYOUTS, RunRecorder, record_run  # noqa: E402
from pixviz.rerun_log.common import GREEN, RED, SLOT_LINE_COLORS  # noqa: E402
from pixviz.rerun_log.readback import read_recording  # noqa: E402

from .helpers import ROOT, TEMPLE, depth_oracle, listening_addresses, require_chromium, run_cli, temple_subset

pytestmark = pytest.mark.skipif(not TEMPLE.is_dir(), reason="shared data (templeRing_colmap) not found")

N_POINTS = 400
GREEN_RGBA = (GREEN[0] << 24) | (GREEN[1] << 16) | (GREEN[2] << 8) | 255
RED_RGBA = (RED[0] << 24) | (RED[1] << 16) | (RED[2] << 8) | 255
from pixviz.util.browser import BROWSER_ARGS, screenshot  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _no_analytics():
    from pixviz.rerun_log.serve import disable_analytics  # `rerun analytics disable`: no phoning home

    disable_analytics()


def oracle_prediction(scene, name: str, *, stride: int = 16, outliers: float = 0.3, seed: int = 0) -> Prediction:
    """What a perfect network would predict for a wavy surface in front of the GT camera, with outliers."""
    cam, pose = scene.camera(name), scene.pose(name)
    rng = np.random.default_rng(seed)
    h, w = cam.height // stride, cam.width // stride
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    uv = np.stack([(jj + 0.5) * stride, (ii + 0.5) * stride], -1).astype(np.float64)
    depth = max(float(pose.transform(np.zeros((1, 3)))[0, 2]), 0.1)  # the scene's origin is in front
    d = depth * (1 + 0.1 * np.sin(uv[..., 0] / 40) + 0.05 * np.cos(uv[..., 1] / 30))
    xyz = unproject(cam, pose, uv.reshape(-1, 2), d.ravel()).reshape(h, w, 3)
    bad = rng.random((h, w)) < outliers
    xyz[bad] += rng.normal(0, 0.3 * depth, (bad.sum(), 3))
    return Prediction(rng.random((h, w)).astype(np.float32), xyz.astype(np.float32), uv, network_ms=1.0)


class OracleLocalizer:
    """A :class:`Localizer` on oracle predictions; ``fail`` names get an empty heatmap (too few keypoints)."""

    def __init__(self, scene, fail: set[str] = frozenset()):
        self.loc = Localizer(scene, model=None)
        self.scene, self.fail, self.results = scene, set(fail), []
        for k, name in enumerate(scene.names):
            pred = oracle_prediction(scene, name, seed=k)
            if name in fail:
                pred.heatmap_hw[:] = 0.0
            self.loc._cache.put(name, pred)

    def prediction(self, name):
        return self.loc.prediction(name)

    def localize(self, name, sel, pnp):
        res = self.loc.localize(name, sel, pnp)
        self.results.append(res)
        return res


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    """templeRing with 6 train and 3 test images, plus a few hundred points (its model has none)."""
    root = temple_subset(tmp_path_factory.mktemp("temple"), n_train=6, n_test=3)
    scene = load_scene(root)
    rng = np.random.default_rng(0)
    for p in rng.normal(0, 0.05, (N_POINTS, 3)):
        scene.reconstruction.add_point3D(p, pycolmap.Track(), rng.integers(0, 255, 3).astype(np.uint8))
    return scene


SEL = SelectConfig(threshold=0.3, nms=1, max_kps=150)


@pytest.fixture(scope="module")
def recorded(small_scene, tmp_path_factory):
    """A recording of the test split, the second query failing, compared with the dense strategy."""
    scene = small_scene
    fail = {scene.test_names[1]}
    loc = OracleLocalizer(scene, fail=fail)
    out = tmp_path_factory.mktemp("rec") / "run.rrd"
    history = [{"iteration": i, "stage": "3d" if i <= 20 else "joint", "l_3d": 1.0 / i, "total": 1.0 / i,
                "lr": 1e-3} for i in range(5, 45, 5)]
    stats = record_run(out, scene, loc, scene.test_names, SEL, PnPConfig(), compare_with="dense", layout="compare",
                       max_points=300, history=history)
    return out, stats, loc.results, scene


def test_recording_has_expected_entities_and_counts(recorded):
    path, stats, results, scene = recorded
    assert stats.n_queries == 3 and stats.n_ok == {"A": 2, "B": 3}
    assert path.is_file() and path.stat().st_size == stats.bytes
    assert stats.bytes < 3_000_000  # 3 JPEG-compressed 640x480 queries (x3 images each) and a small cloud
    c = read_recording(path)
    assert c.application_id == "pixviz" and c.blueprints == 1  # written with its default blueprint

    # static scene: the capped cloud (central 98% per axis first), 6 train frustums, upright transform
    assert 250 <= c.count("/world/points", "Points3D:positions", None) <= 300 and stats.n_points <= 300
    # the train cameras: one entity (one chunk), 8 segments per camera, each named for hover
    assert [e for e in c.entities if e.startswith("/world/train")] == ["/world/train/cameras"]
    assert c.count("/world/train/cameras", "LineStrips3D:strips", None) == 6 * 8
    assert c.at("/world/train/cameras", "LineStrips3D:labels", None) == [n for n in scene.train_names for _ in range(8)]
    assert c.at("/world", "Transform3D:mat3x3", None) is not None
    assert c.at("/", "ViewCoordinates:xyz", None) is not None

    by_slot = {"A": results[0::2], "B": results[1::2]}  # the recorder localizes A then B per image
    for i, name in enumerate(scene.test_names):
        assert c.count("/world/query/gt/image", "EncodedImage:blob", i) == 1
        assert c.at("/world/query/gt/image", "EncodedImage:media_type", i) == ["image/jpeg"]
        for e in ("/world/query/gt/heatmap", "/world/query/gt/overlay"):
            assert c.count(e, "EncodedImage:blob", i) == 1
        assert c.at("/world/query/gt", "Pinhole:image_from_camera", i) is not None
        assert c.at("/world/query/label", "Points3D:labels", i) == [name]
        assert name in c.at("/query/info", "TextDocument:text", i)[0]
        for slot, rs in by_slot.items():
            r = rs[i]
            assert r.name == name
            kp = f"/world/query/gt/{slot}/keypoints"
            assert c.count(kp, "Points2D:positions", i) == r.n_keypoints
            assert sum(c.at(kp, "inlier", i)) == r.n_inliers
            assert c.count(kp, "score", i) == r.n_keypoints
            assert np.allclose(c.at(kp, "score", i), r.scores_N)
            colors = c.at(kp, "Points2D:colors", i)  # packed RGBA
            assert colors.count(GREEN_RGBA) == r.n_inliers and colors.count(RED_RGBA) == r.n_keypoints - r.n_inliers
            assert c.count(f"/world/query/{slot}/points", "Points3D:positions", i) == r.n_keypoints
            assert c.at(f"/metrics/count/{slot}/keypoints", "Scalars:scalars", i) == [r.n_keypoints]
            assert c.at(f"/metrics/count/{slot}/inliers", "Scalars:scalars", i) == [r.n_inliers]
            assert c.at(f"/metrics/ms/{slot}/pnp", "Scalars:scalars", i) is not None
            est = f"/world/query/{slot}/est"
            if r.ok:
                assert c.at(est, "Pinhole:image_from_camera", i) is not None
                assert c.at(f"/metrics/t_err/{slot}", "Scalars:scalars", i) == pytest.approx([r.t_err])
                assert c.at(f"/world/query/gt/{slot}/status", "Boxes2D:sizes", i) is None
            else:  # a failure: the estimate is cleared, a red box and the reason over the image, a marker
                assert r.status == "failed: too few keypoints"
                assert c.at(est, "Clear:is_recursive", i) == [False]  # flat: the estimate is one entity
                assert c.at(est, "Pinhole:image_from_camera", i) is None
                label = c.at(f"/world/query/gt/{slot}/status", "Boxes2D:labels", i)[0]
                assert "FAILED" in label
                assert c.at(f"/metrics/t_err/{slot}_failed", "Scalars:scalars", i) == [0.0]
                assert "FAILED" in c.at("/query/info", "TextDocument:text", i)[0]
    # overview: every query at once; training curve from the checkpoint history
    assert c.count("/world/summary/gt", "Points3D:positions", None) == 3
    assert c.count("/world/summary/A/est", "Points3D:positions", None) == 2
    assert c.count("/world/summary/A/failed", "Points3D:positions", None) == 1
    assert "pixselect" in c.at("/run/summary", "TextDocument:text", None)[0]
    t = read_recording(path, timeline="iteration")
    assert t.steps("/train/loss/l_3d/3d", "Scalars:scalars") == [5, 10, 15, 20]
    assert t.steps("/train/loss/l_3d/joint", "Scalars:scalars") == [25, 30, 35, 40]


def test_rrd_verifies_with_the_rerun_cli(recorded):
    from pixviz.rerun_log.serve import rerun_binary

    proc = subprocess.run([rerun_binary(), "rrd", "verify", str(recorded[0])], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_scene_up_and_subsampling(small_scene):
    from pixviz.rerun_log.static_scene import rotation_to_z, scene_up, subsample_points

    up = scene_up(small_scene)
    assert np.linalg.norm(up) == pytest.approx(1.0)
    R = rotation_to_z(up)
    assert np.allclose(R @ up, [0, 0, 1], atol=1e-9) and np.allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.allclose(rotation_to_z([0, 0, -1.0]) @ [0, 0, -1.0], [0, 0, 1])
    xyz = np.random.default_rng(0).normal(size=(10_000, 3))
    xyz[0] = 1e6  # a stray point is dropped
    idx = subsample_points(xyz, 1000)
    assert len(idx) == 1000 and 0 not in idx and len(set(idx)) == 1000


def test_layouts_build_and_load(tmp_path):
    from rerun.chunk import RrdReader

    proc = subprocess.run([sys.executable, str(ROOT / "layouts" / "build.py"), str(tmp_path)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    for folder in (tmp_path, ROOT / "layouts"):  # freshly built and the committed ones
        for name in LAYOUTS:
            path = folder / f"{name}.rbl"
            assert path.is_file() and 1_000 < path.stat().st_size < 1_000_000
            reader = RrdReader(str(path))
            bps = reader.blueprints()
            assert len(bps) == 1 and bps[0].application_id == "pixviz" and not reader.recordings()
            assert len(reader.store(store=bps[0])) > 0
            assert _time_panel(reader.store(store=bps[0])) == (
                rrb.components.PanelState.Expanded.value, "iteration" if name == "training" else "query")


def _time_panel(store) -> tuple[int, str]:
    """A blueprint's time panel: its state (``rrb.components.PanelState``) and timeline."""
    for chunk in store.stream():
        if chunk.entity_path == "/time_panel":
            batch = chunk.to_record_batch()
            return (batch.column("TimePanelBlueprint:state").to_pylist()[-1][0],
                    batch.column("TimePanelBlueprint:timeline").to_pylist()[-1][0])
    raise AssertionError("the blueprint has no time panel")


def test_recording_chunks_few_and_each_on_its_timeline(recorded):
    """What a web viewer ingests (a few chunks per frame, static ones first) before the first query shows: one
    chunk for all train cameras (it was two per camera: 600 for the demo's 300, minutes of a static scene in a
    software-rendered browser); and the queries only on the query timeline, the training curve only on the
    iteration one (the history used to leave its last iteration set on every query logged after it)."""
    from rerun.chunk import RrdReader

    path = recorded[0]
    chunks = list(RrdReader(str(path)).store().stream())
    assert [ch.entity_path for ch in chunks if ch.is_static and ch.entity_path.startswith("/world/train")] == \
        ["/world/train/cameras"]
    timelines = [(ch.entity_path, set(ch.timeline_names) - {"log_time", "log_tick"}) for ch in chunks
                 if not ch.is_static]
    assert {e for e, _ in timelines if e.startswith("/train/")}  # the history is there
    assert all(tl == ({"iteration"} if e.startswith("/train/") else {"query"}) for e, tl in timelines), \
        sorted((e, sorted(tl)) for e, tl in timelines if tl not in ({"iteration"}, {"query"}))
    bp = RrdReader(str(path))
    assert _time_panel(bp.store(store=bp.blueprints()[0])) == (rrb.components.PanelState.Expanded.value, "query")


def test_recorder_single_strategy_layouts(small_scene, tmp_path):
    loc = OracleLocalizer(small_scene)
    for layout in LAYOUTS:
        out = tmp_path / f"{layout}.rrd"
        with RunRecorder(out, small_scene, layout=layout, labels={"A": "pixselect"}, max_points=50) as rec:
            name = small_scene.test_names[0]
            rec.add({"A": loc.localize(name, SEL, PnPConfig())}, loc.prediction(name))
        c = read_recording(out)
        assert c.blueprints == 1 and c.count("/world/points", "Points3D:positions", None) <= 50
        assert "/world/query/B/est" not in c.entities


def test_training_logger_curves_and_probe(small_scene, tmp_path):
    pytest.importorskip("pixviz.core.network")
    from pixviz.core.network import build_model
    from pixviz.rerun_log.training import training_hook

    model = build_model("tiny", np.zeros(3), 0.1)
    hook = training_hook(small_scene, None, out=tmp_path / "ckpt.pt", probe_every=3)
    for it in range(1, 8):
        stage = "3d" if it <= 4 else "joint"
        losses = {"l_3d": 1.0 / it, "l_rep": 10.0 / it, "total": 1.0 / it, "lr": 1e-3}
        if stage == "joint":
            losses["l_sim"] = 0.5
        hook(it, stage, losses, model)
    hook.rec.flush()
    hook.rec.disconnect()
    c = read_recording(tmp_path / "ckpt.rrd", timeline="iteration")
    assert c.blueprints == 1
    assert c.steps("/train/loss/l_3d/3d", "Scalars:scalars") == [1, 2, 3, 4]
    assert c.steps("/train/loss/l_3d/joint", "Scalars:scalars") == [5, 6, 7]
    assert c.steps("/train/loss/l_sim/joint", "Scalars:scalars") == [5, 6, 7]
    assert c.steps("/train/other/lr", "Scalars:scalars") == list(range(1, 8))
    assert c.steps("/train/probe/heatmap", "Image:buffer") == [1, 3, 6]  # first call, then every 3
    assert c.steps("/train/probe/coord_err", "Image:buffer") == [1, 3, 6]
    assert c.count("/train/probe/image", "EncodedImage:blob", None) == 1
    assert model.training  # left in train mode


def _tiny_checkpoint(scene_root: Path, out: Path) -> Path:
    pytest.importorskip("pixviz.core.checkpoint")
    from pixviz.core.checkpoint import save_checkpoint
    from pixviz.core.network import build_model

    scene = load_scene(scene_root)
    model = build_model("tiny", np.zeros(3), 0.1)
    hist = [{"iteration": 10, "stage": "3d", "l_3d": 0.5, "total": 0.5, "lr": 1e-3}]
    return save_checkpoint(out, model, scene_fingerprint=scene.fingerprint(), history=hist)


def test_record_cli(small_scene, tmp_path):
    ckpt = _tiny_checkpoint(small_scene.root, tmp_path / "tiny.pt")
    out = tmp_path / "cli.rrd"
    proc = run_cli("record", small_scene.root, ckpt, "-o", out, "--compare-with", "dense", "--limit", "2",
                   "--threshold", "0.0", check=True)
    assert "2 queries" in proc.stdout and out.is_file()
    c = read_recording(out)
    assert c.blueprints == 1 and c.steps("/world/query/gt/image", "EncodedImage:blob") == [0, 1]
    assert c.count("/world/query/gt/B/keypoints", "Points2D:positions", 0) > 0
    bad = run_cli("record", small_scene.root, tmp_path / "missing.pt", "-o", out)
    assert bad.returncode == 2 and "missing.pt" in bad.stderr and "Traceback" not in bad.stderr
    bad = run_cli("record", small_scene.root, ckpt, "-o", tmp_path / "x.txt")
    assert bad.returncode == 2 and ".rrd" in bad.stderr


# --- the web viewer in a real browser ---------------------------------------------------------------------------
def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def test_web_viewer_binds_loopback_and_stops(recorded):
    from pixviz.rerun_log.serve import WebViewer

    viewer = WebViewer([recorded[0]]).start()
    try:
        pgid = os.getpgid(viewer.proc.pid)
        for port in (viewer.grpc_port, viewer.web_port):
            assert listening_addresses(port) == {"0100007F"}  # 127.0.0.1 only
        assert viewer.url.startswith("http://127.0.0.1:")
    finally:
        viewer.stop()
    deadline = time.monotonic() + 10
    while _group_alive(pgid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _group_alive(pgid)
    assert not listening_addresses(viewer.grpc_port) and not listening_addresses(viewer.web_port)


def _scene_is_drawn(png: bytes) -> tuple[bool, str]:
    """The 3D view (left 58%, below the top bar, above the plots) shows the recording, not a loading screen:
    many distinct colours, and the GT camera's green (frustum and name label)."""
    import cv2

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].astype(np.int32)
    H, W = img.shape[:2]
    region = img[int(0.08 * H): int(0.62 * H), : int(0.58 * W)]
    quant = region // 16
    distinct = len(np.unique(quant[..., 0] * 256 + quant[..., 1] * 16 + quant[..., 2]))
    green = int((np.abs(region - np.array([40, 200, 60])).sum(-1) < 90).sum())
    std = float(region.std())
    ok = distinct >= 40 and green >= 20 and std > 8
    return ok, f"distinct colours {distinct}, green px {green}, std {std:.1f}"


def _wait_until_drawn(browser_api, url: str, shot: Path, timeout: float = 300) -> tuple[bool, str]:
    """Open ``url`` in headless chromium, screenshot until the 3D view is drawn; the last frame goes to ``shot``."""
    sync_api, chromium = browser_api
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, headless=True, args=BROWSER_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url, wait_until="load", timeout=120_000)
            page.wait_for_selector("canvas", state="visible", timeout=180_000)
            deadline, ok, why, png = time.monotonic() + timeout, False, "no screenshot", b""
            while time.monotonic() < deadline:
                png = screenshot(page)
                ok, why = _scene_is_drawn(png)
                if ok:
                    time.sleep(5)  # images decode asynchronously: let them land, then keep the final frame
                    png = screenshot(page)
                    ok, why = _scene_is_drawn(png)
                    if ok:
                        break
                time.sleep(3)
            shot.write_bytes(png)
            if os.environ.get("PIXVIZ_KEEP_SCREENSHOT"):
                shutil.copy(shot, os.environ["PIXVIZ_KEEP_SCREENSHOT"] + f".{shot.stem}.png")
        finally:
            browser.close()
    return ok, why


def _assert_group_gone(pgid: int) -> None:
    deadline = time.monotonic() + 10
    while _group_alive(pgid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _group_alive(pgid), "the rerun server's process group outlived the test"


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_live_stream_is_drawn_in_chromium(small_scene, tmp_path):
    """Streaming into a live web viewer (what ``pixviz view --rerun`` does) reaches a real browser."""
    browser_api = require_chromium()
    from pixviz.rerun_log import APP_ID, QueryLogger, layout, log_scene
    from pixviz.rerun_log.serve import WebViewer

    loc = OracleLocalizer(small_scene)
    name = small_scene.test_names[0]
    with WebViewer() as viewer:
        pgid = os.getpgid(viewer.proc.pid)
        rec = rr.RecordingStream(APP_ID)
        rec.connect_grpc(viewer.grpc_url, default_blueprint=layout("inspect"))
        info = log_scene(rec, small_scene, max_points=300)
        QueryLogger(rec, small_scene, frustum=info.frustum, extent=info.extent).log(
            0, {"A": loc.localize(name, SEL, PnPConfig())}, loc.prediction(name))
        rec.flush()
        try:
            ok, why = _wait_until_drawn(browser_api, viewer.url, tmp_path / "live.png")
        finally:
            rec.disconnect()
    assert ok, f"the 3D view was not drawn: {why} (screenshot {tmp_path / 'live.png'})"
    _assert_group_gone(pgid)


# The inspect layout at 1280 x 800 (egui lays it out the same on every run): the image panel, the translation
# error plot above its legend, and the expanded time panel's play button and time field (fractions of the page).
# Collapsed, the time panel is a bar at the bottom with the play button at COLLAPSED_PLAY_BUTTON.
IMAGE_BOX = (0.605, 0.075, 1.0, 0.35)
T_ERR_PLOT_BOX = (0.02, 0.665, 0.145, 0.725)
PLAY_BUTTON = (27 / 1280, 665 / 800)
TIME_FIELD = (445 / 1280, 665 / 800)
COLLAPSED_PLAY_BUTTON = (27 / 1280, 786 / 800)


def _rgb(png: bytes) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].astype(np.int32)


def _region(img: np.ndarray, box) -> np.ndarray:
    H, W = img.shape[:2]
    return img[int(box[1] * H): int(box[3] * H), int(box[0] * W): int(box[2] * W)]


def _image_shown(png: bytes, images: list[np.ndarray]) -> tuple[int, float]:
    """Which of ``images`` the image panel draws (its index, -1 for none) and how well it matches: the panel's
    non-background box, correlated (grey levels) with each image resized to it."""
    import cv2

    r = _region(_rgb(png), IMAGE_BOX)
    bg = np.median(r[:4, :40].reshape(-1, 3), 0)
    mask = (np.abs(r - bg).sum(-1) > 40).astype(np.uint8)
    # The image is the largest blob once thin strokes are opened away: the next panel's header text and the
    # divider lines inside the box are not part of it (they made the bounding box of all changed pixels too big).
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    n, _labels, stats, _ = cv2.connectedComponentsWithStats(mask)
    if n < 2 or stats[1:, cv2.CC_STAT_AREA].max() < 1000:
        return -1, 0.0
    x, y, w, h = stats[1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])), :4]
    crop = cv2.cvtColor(r[y: y + h, x: x + w].astype(np.uint8), cv2.COLOR_RGB2GRAY)
    corr = []
    for im in images:
        t = cv2.cvtColor(cv2.resize(im, crop.shape[::-1], interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)
        corr.append(float(np.corrcoef(crop.ravel().astype(np.float64), t.ravel().astype(np.float64))[0, 1]))
    best = int(np.nanargmax(corr))
    return (best, corr[best]) if corr[best] > 0.8 else (-1, corr[best])


def _playing(png: bytes, at=PLAY_BUTTON) -> bool:
    """The time panel's play button at ``at`` is lit (blue): playing, or following the stream."""
    px = _button(png, at)
    return bool(((px[:, 2] > 180) & (px[:, 0] < 120)).mean() > 0.3)


def _button(png: bytes, at) -> np.ndarray:
    img = _rgb(png)
    H, W = img.shape[:2]
    return img[int(at[1] * H) - 6: int(at[1] * H) + 6, int(at[0] * W) - 6: int(at[0] * W) + 6].reshape(-1, 3)


def _time_controls(png: bytes, at=PLAY_BUTTON) -> bool:
    """The play button is drawn at ``at``: lit (playing / following), or its dark icon on the light panel (paused)."""
    px = _button(png, at)
    grey = px.mean(1)
    return _playing(png, at) or bool((grey > 200).mean() > 0.4 and (grey < 120).mean() > 0.05)


def _until(page, check, timeout: float):
    """Screenshots until ``check(png)`` is true (then that screenshot), or the last one after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        png = screenshot(page)
        if check(png) or time.monotonic() > deadline:
            return png
        time.sleep(2)


def _lit_bar_y(png: bytes) -> float | None:
    """The row of the lit play button (a blue square about 20 px wide at the left edge, below the views) as a
    fraction of the height, or None: the panels' heights vary from load to load (the controls at 665 of 800 px, in
    some loads at 615, where the fixed position saw nothing)."""
    img = _rgb(png)
    H = img.shape[0]
    blue = ((img[:, 18:36, 2] > 180) & (img[:, 18:36, 0] < 120)).mean(1)
    rows = [y for y in range(int(0.5 * H), H - 8) if blue[y - 8:y + 8].mean() > 0.5]
    return None if not rows else (rows[0] + rows[-1]) / 2 / H


def _go_to_step(page, step: int, bar_y: float = TIME_FIELD[1]) -> None:
    """Type ``step`` into the expanded time panel's time field (on the controls' row ``bar_y``), as a user would."""
    page.mouse.dblclick(TIME_FIELD[0] * 1280, bar_y * 800)
    page.keyboard.press("Control+A")
    page.keyboard.type(str(step))
    page.keyboard.press("Enter")


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_demo_sized_recording_shows_the_first_query_in_chromium(tmp_path):
    """The demo's recording size (100 queries x 2 strategies, a training curve, the inspect layout), served from a
    file as ``pixviz record --serve`` serves it: the queries arrive (not only the static scene), the time panel is
    expanded, typing a query's step into its time field draws that query's image (the first, then the last), the
    error plot is drawn and the 3D view follows the query.

    Each wait is for a state, not a moment: the play button lit while the stream is followed was the first
    check, and was missed when the stream ended between two screenshots (2 of 3 runs once waited 400 s)."""
    sync_api, chromium = require_chromium()
    from pixviz.rerun_log.serve import WebViewer
    from pixviz.viewer.oracle import OracleLocalizer as WallOracle
    from pixviz.viewer.oracle import make_wall_scene

    scene = make_wall_scene(tmp_path / "wall")
    names = [scene.names[k % len(scene.names)] for k in range(100)]  # 21 images, each a query several times
    history = [{"iteration": i, "stage": "3d" if i <= 2000 else "joint", "l_3d": 1.0 / i, "total": 1.0 / i,
                "lr": 1e-3} for i in range(25, 4001, 25)]
    stats = record_run(tmp_path / "demo.rrd", scene, WallOracle(scene), names, SelectConfig(), PnPConfig(),
                       compare_with="dense", layout="inspect", history=history)
    assert stats.n_queries == 100 and stats.n_history == len(history)
    images = [scene.load_rgb(n) for n in scene.names]
    first, last = scene.names.index(names[0]), scene.names.index(names[-1])
    assert first != last
    shots = tmp_path / "shots"
    shots.mkdir()
    with WebViewer([stats.path]) as viewer:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, headless=True, args=BROWSER_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.goto(viewer.url, wait_until="load", timeout=120_000)
                # the queries arrive: some query's image is drawn, with the time controls above the streams
                png = _until(page, lambda png: _image_shown(png, images)[0] >= 0 and (
                    _time_controls(png) or _lit_bar_y(png) is not None), 600)
                (shots / "loaded.png").write_bytes(png)
                assert _image_shown(png, images)[0] >= 0, f"no query drawn: {_image_shown(png, images)} ({shots})"
                bar = _lit_bar_y(png) or PLAY_BUTTON[1]
                # expanded: the controls above the streams, not at the bottom edge where the collapsed panel has them
                assert bar < 0.9 and (_time_controls(png) or _lit_bar_y(png) is not None), \
                    f"the time panel is not expanded, collapsed: {_time_controls(png, COLLAPSED_PLAY_BUTTON)} ({shots})"
                button = (PLAY_BUTTON[0], bar)
                for _ in range(3):  # pause, as a user would; a click while the stream still loads can be lost
                    if not _playing(png, button):
                        break
                    page.mouse.click(button[0] * 1280, bar * 800)
                    png = _until(page, lambda png: not _playing(png, button), timeout=30)
                assert not _playing(png, button)
                steps = {}
                for step, index in (("first", first), ("last", last)):
                    _go_to_step(page, 0 if step == "first" else len(names) - 1, bar)
                    png = _until(page, lambda png, i=index: _image_shown(png, images)[0] == i, timeout=120)
                    (shots / f"{step}.png").write_bytes(png)
                    steps[step] = png
                if os.environ.get("PIXVIZ_KEEP_SCREENSHOT"):
                    shutil.copy(shots / "first.png", os.environ["PIXVIZ_KEEP_SCREENSHOT"] + ".demo_sized.png")
            finally:
                browser.close()
    for step, index in (("first", first), ("last", last)):
        shown, corr = _image_shown(steps[step], images)
        assert shown == index, f"the {step} query's image is not drawn: best match {shown} ({corr:.2f}), {shots}"
    plot = _region(_rgb(steps["first"]), T_ERR_PLOT_BOX)
    red = int((np.abs(plot - np.array(SLOT_LINE_COLORS["A"])).sum(-1) < 60).sum())
    assert red >= 30, f"the translation error plot is not drawn ({red} red pixels above its legend), {shots}"
    # the 3D view draws each query's cameras: it changes from the first query to the last (5% of its pixels
    # measured; the static scene alone would not change at all)
    views = [_region(_rgb(steps[k]), (0.0, 0.08, 0.58, 0.62)) for k in ("first", "last")]
    changed = float((np.abs(views[0] - views[1]).sum(-1) > 60).mean())
    assert changed > 0.01, f"the 3D view does not change between queries ({changed:.2%} of its pixels), {shots}"


# --- the synthetic scene (z up, GT depth) ------------------------------------------------------------------------
def test_synthetic_scene_upright_record_and_dense_probe(tiny_scene, tmp_path):
    from pixviz.rerun_log.static_scene import scene_up
    from pixviz.rerun_log.training import Probe

    scene = load_scene(tiny_scene)
    assert scene.has_depth and np.allclose(scene_up(scene), [0, 0, 1])  # synthetic scenes are z up
    loc = OracleLocalizer(scene)
    names = scene.test_names[:2]
    for k, n in enumerate(names):
        loc.loc._cache.put(n, depth_oracle(scene, n, seed=k))
    stats = record_run(tmp_path / "synth.rrd", scene, loc, names, SEL, PnPConfig(), layout="overview")
    assert stats.n_queries == 2 and stats.n_ok["A"] == 2
    cap = min(scene.num_points3D, 50_000)
    assert 0.9 * cap <= stats.n_points <= cap  # the central 98% per axis, capped
    c = read_recording(stats.path)
    assert np.allclose(np.array(c.at("/world", "Transform3D:mat3x3", None)[0]).reshape(3, 3), np.eye(3))
    for i, r in enumerate(loc.results):
        assert r.ok and r.t_err < 0.05 * scene.extent()
        assert c.count("/world/query/gt/A/keypoints", "Points2D:positions", i) == r.n_keypoints
        assert sum(c.at("/world/query/A/points", "inlier", i)) == r.n_inliers
    # the probe's error is dense against GT depth: small for the oracle, NaN (black) in the sky only
    probe = Probe.from_scene(scene, names[0])
    err = probe.coord_error(depth_oracle(scene, names[0], noise=0.0))
    valid = np.isfinite(err)
    assert valid.mean() > 0.3 and np.nanmedian(err) < 1e-3 * scene.extent()
