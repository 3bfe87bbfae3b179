"""The interactive debugger: server side driven through its GUI handles (no browser), and a real browser end to end.

The scene is :mod:`pixviz.viewer.oracle`'s wall with oracle network outputs (no training needed). Every server
binds 127.0.0.1 on a free port and is stopped at the end of its test.
"""

from __future__ import annotations

import os
import time
import urllib.request
from pathlib import Path

import numpy as np
import plotly  # noqa: E402,F401  (required dependencies: a broken install must fail, not skip)
import pytest
import viser  # noqa: E402,F401

from pixviz.rerun_log.serve import free_port  # noqa: E402
from pixviz.util.browser import BROWSER_ARGS, screenshot  # noqa: E402
from pixviz.util.errors import PixvizError
from pixviz.viewer.debugger import ViewerApp, is_loopback  # noqa: E402
from pixviz.viewer.export import safe_export_dir  # noqa: E402
from pixviz.viewer.oracle import OracleLocalizer, make_wall_scene  # noqa: E402

from .helpers import ROOT, require_chromium, run_cli


def http_ok(url: str) -> bool:
    with urllib.request.urlopen(url, timeout=10) as resp:
        return resp.status == 200 and b"<html" in resp.read(4096).lower()


@pytest.fixture(scope="module")
def wall(tmp_path_factory):
    return make_wall_scene(tmp_path_factory.mktemp("wall"))


class CountingOracle(OracleLocalizer):
    """Counts the "network" runs: re-selection and PnP must never re-run it."""

    runs = 0

    def prediction(self, name):
        if name not in self._cache:
            CountingOracle.runs += 1
        return super().prediction(name)


@pytest.fixture
def app(wall, tmp_path):
    CountingOracle.runs = 0
    a = ViewerApp(wall, CountingOracle(wall), host="127.0.0.1", port=free_port(), export_dir=tmp_path / "exports")
    try:
        assert a.wait_split(60)
        yield a
    finally:
        a.stop()


def test_serves_on_loopback_with_the_scene(app, wall):
    assert app.server.get_host() == "127.0.0.1" and app.url.startswith("http://127.0.0.1:")
    from .helpers import listening_addresses

    port = int(app.url.rstrip("/").rsplit(":", 1)[1])
    assert listening_addresses(port) == {"0100007F"}  # the socket is on 127.0.0.1, nothing else
    assert http_ok(app.url)
    assert list(app.scene3d.test_frustums) == wall.test_names
    assert app.scene3d.points.precision == "float32" and len(app.scene3d.points.points) == wall.num_points3D
    assert len(app.scene3d.train_cams.points) == 8 * len(wall.train_names)  # 8 segments per train frustum
    # every test frustum was coloured by its error once the split pass ended
    assert all(c != (215, 215, 215) for c in app.scene3d.test_colors.values())
    assert app.results["A"].ok and app.scene3d.gt.visible and app.scene3d.est["A"].visible
    assert not is_loopback("0.0.0.0") and is_loopback("127.0.0.1") and is_loopback("localhost")


def test_strategy_change_moves_the_selected_estimate(app):
    before = app.results["A"]
    assert before.ok and before.select.strategy == "pixselect"
    app.set_settings(select="dense")
    after = app.results["A"]
    assert after.ok and after.select.strategy == "dense" and after.name == before.name
    assert after.n_keypoints > 3 * before.n_keypoints
    assert not np.array_equal(after.pose.t, before.pose.t)
    np.testing.assert_allclose(app.scene3d.est["A"].position, after.pose.center, atol=1e-5)
    assert f"query **{after.name}** (1/{len(app.names)}) updated in" in app.status.content
    assert np.isfinite(app.last_update_ms) and app.last_update_ms > 0
    # the 2D panel and the per-query figure follow
    assert app.panels["A"] is not None and app.panels["A"].shape[1] == 560
    assert app.fig_query.data[2].y[0] == after.n_keypoints


def test_settings_reuse_cached_network_outputs(app, wall):
    runs = CountingOracle.runs
    assert runs == len(wall.test_names)  # the split pass ran the "network" once per query
    for th, nms, kps, pnp, reproj, it in [(0.3, 1, 100, "pycolmap", 2.0, 200),
                                          (0.6, 3, 50, "poselib", 8.0, 50),
                                          (0.5, 2, 400, "opencv", 4.0, 1000)]:
        app.set_settings(threshold=th, nms=nms, max_kps=kps, pnp=pnp, reproj_threshold=reproj, iterations=it)
        r = app.results["A"]
        assert r.select.threshold == th and r.select.nms == nms and r.pnp.backend == pnp and r.pnp.iterations == it
        assert r.n_keypoints <= kps
    for _ in range(3):
        app.step(+1)
    assert CountingOracle.runs == runs
    assert len(app.update_ms_history) >= 10 and np.isfinite(app.last_update_ms)


def test_compare_mode_shows_both_sets(app):
    app.compare.value = True
    app.set_settings("B", select="random", max_kps=300)
    assert app.wait_split(60)
    a, b = app.results["A"], app.results["B"]
    assert a is not None and b is not None and b.select.strategy == "random" and a.select.strategy == "pixselect"
    assert app.image_b.visible and app.panels["B"] is not None and app.folder_b.visible
    # per-query figure: A's bars and B's bars carry their own counts
    assert [app.fig_query.data[k].y[0] for k in (2, 7)] == [a.n_keypoints, b.n_keypoints]
    assert all(app.fig_query.data[k].visible for k in range(10))
    # split-wide CDF: one curve per set over the whole test split
    assert set(app.split_results) == {"A", "B"}
    assert all(len(app.split_results[k]) == len(app.names) for k in "AB")
    assert len(app.fig_cdf.data[0].x) > 1 and len(app.fig_cdf.data[2].x) > 1
    assert set(app.split_summary) == {"A", "B"}
    assert app.scene3d.est["B"].visible
    app.compare.value = False
    assert app.results["B"] is None and not app.image_b.visible and not app.fig_query.data[5].visible


def test_cdf_recomputes_when_settings_change(app):
    first = list(app.fig_cdf.data[0].x)
    app.set_settings(select="dense")
    assert app.wait_split(60)
    assert list(app.fig_cdf.data[0].x) != first
    assert all(r.select.strategy == "dense" for r in app.split_results["A"].values())
    assert app.split_progress.value == 100.0 and "localizations" in app.split_status.content


def test_bad_settings_give_a_failed_result_and_the_server_keeps_answering(app):
    app.set_settings(threshold=1.0)  # the oracle's heatmap never reaches 1: nothing selected
    r = app.results["A"]
    assert r.status == "failed: too few keypoints" and r.pose is None
    assert not app.scene3d.est["A"].visible and "too few keypoints" in app.diagnosis.content
    assert app.fig_query.data[0].text[0] == "failed"
    assert http_ok(app.url)
    app.set_settings(threshold=0.5, iterations=0)  # out of the GUI's range, as a typed number can be
    assert app.results["A"].status.startswith("failed: invalid setting") and http_ok(app.url)
    app.set_settings(iterations=1000, reproj_threshold=-1.0)
    assert app.results["A"].status.startswith("failed: invalid setting")
    app.set_settings(reproj_threshold=4.0)
    assert app.results["A"].ok
    # a callback that raises: the error is shown, the server lives on
    app.engine.localize = lambda *a, **k: (_ for _ in ()).throw(RuntimeError("boom"))
    app.set_settings(max_kps=120)
    assert app.errors and "boom" in app.errors[-1] and "boom" in app.status.content
    assert http_ok(app.url)


def test_query_picker_order_and_frustum_click(app, wall):
    names = wall.test_names
    app.index.value = 2
    assert app.selected == names[2] and app.query.value == names[2]
    app.query.value = names[4]
    assert app.selected == names[4] and app.index.value == 4
    app.step(+1)
    assert app.selected == names[5]
    app.step(-1)
    app.step(-1)
    assert app.selected == names[3]
    app.scene3d._clicked(names[1])  # what a click on a test frustum calls
    assert app.selected == names[1] and app.results["A"].name == names[1]
    np.testing.assert_allclose(app.scene3d.gt.position, wall.pose(names[1]).center, atol=1e-5)
    app.order_by.value = "worst error first"
    worst = max(app.split_results["A"].values(), key=lambda r: r.t_err if np.isfinite(r.t_err) else np.inf)
    assert app.order[0] == worst.name == names[-1]  # the oracle's hard query
    assert list(app.query.options) == app.order and app.index.value == app.order.index(app.selected)
    app.index.value = 0
    assert app.selected == worst.name
    app.order_by.value = "name"
    assert app.order == sorted(names)


def test_diagnosis_names_the_failure(app, wall):
    # OpenCV at 4 px, as the oracle's hard query was made for (PoseLib at the cells' 16 px finds a pose 2% off)
    app.set_settings(pnp="opencv", reproj_threshold=4.0)
    app.select(wall.test_names[-1])  # mostly outliers, uninformative heatmap
    text = app.diagnosis.content
    assert "median 3D err vs GT" in text and "on sky" in text
    r = app.results["A"]
    # the oracle's hard query: PnP (seeded) converges on a few outliers, far off (37% of the extent)
    assert r.ok and r.t_err > 0.1 * app.extent and r.n_inliers < 15
    assert f"**A**: inaccurate: only {r.n_inliers} inliers" in text and "predicted 3D coordinates are off" in text
    app.select(wall.test_names[0])
    assert "localized (within" in app.diagnosis.content


def test_export_stays_inside_its_folder(app, tmp_path):
    root = app.export_root
    for bad in ("../escape", "/tmp/abs", "..", "", "a/b", "a\\b", ".hidden", "x" * 80):
        with pytest.raises(PixvizError):
            safe_export_dir(root, bad)
    root.mkdir(parents=True, exist_ok=True)
    (root / "link").symlink_to(tmp_path, target_is_directory=True)
    with pytest.raises(PixvizError, match="leaves"):
        safe_export_dir(root, "link")
    app.export_name.value = "../../etc"
    app._on_export(None)  # the GUI button's path: refused, shown, no exception
    assert "refused" in app.action_status.content and not (root.parent.parent / "etc" / "query.json").exists()
    app.compare.value = True
    assert app.wait_split(60)
    out = app.export("run-1")
    assert out == root / "run-1"
    files = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert {"query.json", "panel_A.png", "panel_B.png", "figure_query.json", "figure_cdf.json",
            "split_A/results.jsonl", "split_B/poses.txt"} <= files
    assert all(p.resolve().is_relative_to(root) for p in out.rglob("*"))


def _handshake(port: int, headers: dict[str, str]) -> int:
    """The HTTP status of a websocket upgrade to the viewer with these headers (as a browser would send it)."""
    import socket

    lines = ["GET / HTTP/1.1", "Upgrade: websocket", "Connection: Upgrade", "Sec-WebSocket-Version: 13",
             "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==", f"Sec-WebSocket-Protocol: viser-v{viser.__version__}",
             *(f"{k}: {v}" for k, v in headers.items())]
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        return int(sock.recv(1024).split(b" ", 2)[1])


def test_websockets_from_other_sites_are_refused(wall, tmp_path):
    """A page of another site open in the user's browser must not drive the viewer (cross-site websocket)."""
    from pixviz.viewer.origin import origin_allowed

    app = ViewerApp(wall, OracleLocalizer(wall), host="127.0.0.1", port=free_port(), export_dir=tmp_path,
                    allowed_origins=("http://notebook.example:8888",))
    try:
        own = f"127.0.0.1:{app.port}"
        assert _handshake(app.port, {"Host": own, "Origin": f"http://{own}"}) == 101  # the viewer's own page
        assert _handshake(app.port, {"Host": f"localhost:{app.port}", "Origin": f"http://localhost:{app.port}"}) == 101
        assert _handshake(app.port, {"Host": own}) == 101  # no Origin: not a browser
        assert _handshake(app.port, {"Host": own, "Origin": "http://notebook.example:8888"}) == 101  # listed
        assert _handshake(app.port, {"Host": own, "Origin": "http://evil.example"}) == 403
        assert _handshake(app.port, {"Host": own, "Origin": "null"}) == 403  # a sandboxed frame or a file
        rebound = f"evil.example:{app.port}"  # DNS rebinding: same-origin with itself, not with the viewer
        assert _handshake(app.port, {"Host": rebound, "Origin": f"http://{rebound}"}) == 403
        assert http_ok(app.url)  # the page itself is still served
    finally:
        app.stop()
    assert origin_allowed("http://10.0.0.5:8080", "10.0.0.5:8080", bind_host="10.0.0.5")  # --host 10.0.0.5
    assert not origin_allowed("http://10.0.0.6:8080", "10.0.0.6:8080", bind_host="10.0.0.5")


def test_send_to_rerun_writes_a_recording(app):
    where = app.send_to_rerun()
    path = Path(where)
    assert path.is_file() and path.resolve().is_relative_to(app.export_root)
    app.rerun.stop()
    from pixviz.rerun_log.readback import read_recording

    c = read_recording(path)  # the selected query, at step 0: its image, and slot A's keypoints and inliers
    r = app.results["A"]
    assert c.application_id == "pixviz" and c.at("/world/query/label", "Points3D:labels", 0) == [app.selected]
    assert c.count("/world/query/gt/image", "EncodedImage:blob", 0) == 1
    kp = "/world/query/gt/A/keypoints"
    assert c.count(kp, "Points2D:positions", 0) == r.n_keypoints > 0 and sum(c.at(kp, "inlier", 0)) == r.n_inliers


def test_no_checkpoint_and_no_database_is_a_user_error(wall, tmp_path):
    from pixviz.core.localizer import Localizer

    with pytest.raises(PixvizError, match="nothing to localize with"):
        ViewerApp(wall, Localizer(wall, model=None), port=free_port(), export_dir=tmp_path)
    proc = run_cli("view", wall.root, "--port", str(free_port()))
    assert proc.returncode == 2 and "nothing to localize with" in proc.stderr and "Traceback" not in proc.stderr
    proc = run_cli("view", tmp_path / "missing")
    assert proc.returncode == 2 and "scene folder not found" in proc.stderr
    assert run_cli("view", "--help").returncode == 0


def test_without_a_checkpoint_the_viewer_offers_sift_and_xfeat(tiny_scene, tmp_path):
    from pixviz.viewer.launch import open_app

    app = open_app(tiny_scene, None, port=free_port(), export_dir=tmp_path)
    try:
        assert app.strategies == ["sift", "xfeat"] and list(app.controls_a.strategy.options) == ["sift", "xfeat"]
        assert app.wait_split(300) and len(app.split_results["A"]) == len(app.names)
        r = app.results["A"]
        assert r.select.strategy == "sift" and r.pnp.backend == "poselib" and r.pnp.reproj_threshold == 4.0
        assert "on person" in app.diagnosis.content and "median 3D err vs GT" in app.diagnosis.content
        app.set_settings(pnp="pycolmap", reproj_threshold=6.0)
        assert app.results["A"].pnp.backend == "pycolmap" and app.results["A"].timings["extract"] > 0
        assert app.opacity.disabled  # no heatmap without a network
        app.set_settings(select="pixselect")  # not offered here; forced anyway: a failed result, no crash
        assert app.results["A"].status == ("failed: invalid setting: strategy 'pixselect' needs a checkpoint "
                                           "(only sift runs without one)")
        assert http_ok(app.url)
    finally:
        app.stop()


# --- a real browser ---------------------------------------------------------------------------------------------
def _plotly_titles(page) -> list[str]:
    return page.evaluate("""() => Array.from(document.querySelectorAll('.js-plotly-plot'))
                                 .map(el => (el.layout && el.layout.title && el.layout.title.text) || '')""")


def _canvas_stats(png: bytes) -> tuple[float, int]:
    import cv2

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    quant = (img // 32).reshape(-1, 3)
    return float(img.std()), len(np.unique(quant, axis=0))


def _small_png(src: bytes, dst: Path, width: int = 1100) -> None:
    """A palette PNG under ~300 KB for the README."""
    import io

    from PIL import Image

    im = Image.open(io.BytesIO(src)).convert("RGB")
    im = im.resize((width, round(im.height * width / im.width)), Image.LANCZOS)
    im.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(dst, optimize=True)


def _gate_outcome() -> tuple[type | None, str]:
    """What :func:`require_chromium` does: the outcome it raises (skip, fail) and its message, or None."""
    try:
        require_chromium()
    except BaseException as e:  # noqa: BLE001 - pytest's skip and fail are BaseExceptions
        return type(e), str(e)
    return None, ""


def test_browser_tests_skip_without_chromium_but_fail_under_ci(monkeypatch, tmp_path):
    """The shared gate of every browser test: a missing chromium skips outside CI, and fails the run under
    ``CI=true`` (a CI image without a browser must not pass by skipping)."""
    from pixviz.util import browser

    monkeypatch.delenv("PIXVIZ_CHROMIUM", raising=False)
    monkeypatch.setattr(browser, "CHROMIUM", tmp_path / "no-chromium")
    monkeypatch.delenv("CI", raising=False)
    kind, msg = _gate_outcome()
    assert kind is pytest.skip.Exception and f"chromium not found at {tmp_path / 'no-chromium'}" in msg
    monkeypatch.setenv("CI", "true")
    kind, msg = _gate_outcome()
    assert kind is pytest.fail.Exception
    assert msg.startswith("browser test under CI=true: chromium not found at") and "no-chromium" in msg
    monkeypatch.setattr(browser, "CHROMIUM", Path("/usr/bin/chromium"))
    monkeypatch.setenv("PIXVIZ_CHROMIUM", str(tmp_path / "elsewhere"))  # the variable points the tests elsewhere
    kind, msg = _gate_outcome()
    assert kind is pytest.fail.Exception and "elsewhere" in msg


@pytest.mark.slow
def test_browser_end_to_end(app, tmp_path):
    sync_api, chromium = require_chromium()
    app.compare.value = True
    assert app.wait_split(60)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, headless=True, args=BROWSER_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(app.url)
            page.wait_for_selector("canvas", timeout=60_000)
            page.wait_for_function("() => document.querySelectorAll('.js-plotly-plot').length >= 3 && "
                                   "Array.from(document.querySelectorAll('.js-plotly-plot')).every(e => e.layout)",
                                   timeout=60_000)
            before = _plotly_titles(page)
            assert app.selected in before[0]
            # change the query from the GUI, as a user does
            page.get_by_role("button", name="Next").click()
            deadline = time.monotonic() + 30
            while app.selected == app.names[0] and time.monotonic() < deadline:
                time.sleep(0.1)
            assert app.selected == app.names[1]
            page.wait_for_function("(name) => { const el = document.querySelector('.js-plotly-plot');"
                                   " return el && el.layout && el.layout.title.text.includes(name); }",
                                   arg=app.selected, timeout=30_000)
            after = _plotly_titles(page)
            assert after[0] != before[0] and app.selected in after[0]
            time.sleep(1.5)  # let the software renderer draw the new frustum
            # the 3D canvas is drawn: many colours, not one flat background
            canvas = page.locator("canvas").first
            std, n_colors = _canvas_stats(screenshot(page, element=canvas))
            assert std > 10 and n_colors > 20, (std, n_colors)
            close = page.locator("button.mantine-Notification-closeButton")
            if close.count():
                close.first.click()
                time.sleep(0.3)
            shot = screenshot(page)
            (tmp_path / "viewer.png").write_bytes(shot)
            if os.environ.get("PIXVIZ_WRITE_SCREENSHOT"):
                (ROOT / "docs").mkdir(exist_ok=True)
                _small_png(shot, ROOT / "docs" / "viewer.png")
            # "snap view": the browser's camera moves behind the selected query's camera
            app.snap.value = True
            client = next(iter(app.server.get_clients().values()))
            pose = app.scene.pose(app.selected)
            expected = pose.center - pose.R[2] * 0.12 * app.extent + -pose.R[1] * 0.03 * app.extent
            deadline = time.monotonic() + 20
            while np.linalg.norm(client.camera.position - expected) > 0.05 * app.extent and time.monotonic() < deadline:
                time.sleep(0.2)
            assert np.linalg.norm(client.camera.position - expected) <= 0.05 * app.extent
        finally:
            browser.close()
    assert http_ok(app.url)


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def test_many_clients_changing_settings(app):
    """4 simulated clients at once, 100 changes each (each change runs the callbacks, as a browser's message does)
    and 4 "Next" clicks each, while HTTP is answered. Each client owns one setting; the last changes are issued
    after every other change (a barrier), by all clients at once, each with a value none of its earlier changes
    had: the end state must be every client's last change (none lost to the update queue's merging: requests
    that arrive while an update runs), and every click must have moved the selection (16 steps). Memory stays
    bounded."""
    import threading

    n, clicks_at = 100, (0, 25, 50, 75)
    rng = np.random.default_rng(0)
    plans = {"threshold": [float(v) for v in rng.choice([0.2, 0.3, 0.4, 0.6, 0.99], n - 1)] + [0.45],
             "nms": [int(v) for v in rng.integers(0, 4, n - 1)] + [5],
             "max_kps": [int(v) for v in rng.integers(2, 40, n - 1) * 10] + [123],
             "reproj_threshold": [float(v) for v in rng.choice([2.0, 3.0, 6.0, 8.0], n - 1)] + [5.5]}
    assert all(plan[-1] not in plan[:-1] for plan in plans.values())
    errors, answers, done = [], [], []
    rss0 = _rss_mb()
    start = app.order.index(app.selected)
    last_round = threading.Barrier(len(plans), timeout=120)

    def client(key, plan):
        try:
            for j, value in enumerate(plan):
                if j == len(plan) - 1:
                    last_round.wait()  # every client's other changes are issued: now the last ones, all at once
                app.set_settings(**{key: value})
                if j in clicks_at:
                    app.step(+1)
            done.append(key)
        except Exception as e:  # noqa: BLE001 - any escape is the failure this test looks for
            errors.append(e)

    threads = [threading.Thread(target=client, args=item) for item in plans.items()]
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads) and len(answers) < 200:
        answers.append(http_ok(app.url))
    for t in threads:
        t.join()
    assert not errors and sorted(done) == sorted(plans) and answers and all(answers)
    r = app.results["A"]
    assert (r.select.threshold, r.select.nms, r.select.max_kps, r.pnp.reproj_threshold) == (0.45, 5, 123, 5.5)
    assert r.name == app.selected == app.order[(start + len(plans) * len(clicks_at)) % len(app.order)]
    assert app.errors == [] and http_ok(app.url)
    assert _rss_mb() - rss0 < 300  # bounded: caches are capped
