"""The commands no other test runs, end to end through the CLI: ``localize``, ``bench --json``, ``demo --preset
tiny --no-serve``, ``python app.py SCENE CKPT`` and ``record --serve``.

All run on the session's tiny scene and its (untrained) checkpoint, so they check the commands' paths and files,
not accuracy. Servers bind 127.0.0.1 on a free port, are waited for a bounded number of polls, and are stopped
with SIGINT (what Ctrl-C sends) at the end of their test.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from pixviz.data.scene import load_scene
from pixviz.rerun_log.serve import free_port

from .helpers import ROOT, listening_addresses, run_cli

LOOPBACK = "0100007F"  # 127.0.0.1 as /proc/net/tcp writes it
POLLS = 1200  # 0.25 s apart: the bound on waiting for a server (a count, not a time check)


def _rows(results_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (results_dir / "results.jsonl").read_text().splitlines() if line.strip()]


def _pose_lines(results_dir: Path) -> dict[str, list[float]]:
    """``poses.txt`` parsed: name -> [qw qx qy qz tx ty tz]; every line must have exactly that shape."""
    out = {}
    for line in (results_dir / "poses.txt").read_text().splitlines():
        name, *values = line.split()
        assert len(values) == 7, line
        v = [float(x) for x in values]
        assert all(math.isfinite(x) for x in v), line
        assert math.isclose(math.hypot(*v[:4]), 1.0, abs_tol=1e-6), line  # a unit quaternion
        assert name not in out, f"{name} twice in poses.txt"
        out[name] = v
    return out


def _check_results(results_dir: Path, test_names: list[str]) -> list[dict]:
    """One row per test image, in order; each status ok or failed: REASON; poses.txt has exactly the ok rows."""
    rows = _rows(results_dir)
    assert [r["name"] for r in rows] == test_names
    for r in rows:
        assert r["status"] == "ok" or re.fullmatch(r"failed: \S.*", r["status"]), r["status"]
        assert set(r["timings"]) >= {"network", "select", "pnp", "total"}
    poses = _pose_lines(results_dir)
    ok = [r for r in rows if r["status"] == "ok"]
    assert list(poses) == [r["name"] for r in ok]
    for r in ok:
        want = [*r["pose"]["qvec"], *r["pose"]["tvec"]]
        assert poses[r["name"]] == pytest.approx(want, rel=1e-8, abs=1e-8)
    return rows


def _sigint_default():
    """A child started from a backgrounded shell inherits SIGINT ignored; Ctrl-C must reach it here."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(args: list[str], tmp_path: Path, tag: str) -> tuple[subprocess.Popen, Path, Path]:
    out, err = tmp_path / f"{tag}.out", tmp_path / f"{tag}.err"
    with open(out, "w") as fo, open(err, "w") as fe:
        proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=fo, stderr=fe, cwd=tmp_path,
                                env={**os.environ, "PIXVIZ_PROGRESS": "0"}, preexec_fn=_sigint_default)
    return proc, out, err


def _wait_for(pattern: str, path: Path, proc: subprocess.Popen) -> re.Match:
    for _ in range(POLLS):
        m = re.search(pattern, path.read_text())
        if m:
            return m
        if proc.poll() is not None:
            break
        time.sleep(0.25)
    raise AssertionError(f"no {pattern!r} in the output (exit code {proc.poll()}):\n{path.read_text()[-3000:]}")


def _get(url: str, proc: subprocess.Popen) -> bytes:
    """The body of ``url`` once the server answers 200 (bounded polls)."""
    for _ in range(POLLS):
        try:
            with urllib.request.urlopen(url, timeout=10) as resp:
                if resp.status == 200:
                    return resp.read()
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        assert proc.poll() is None, f"the server exited with code {proc.returncode}"
        time.sleep(0.25)
    raise AssertionError(f"{url} never answered")


def _stop(proc: subprocess.Popen) -> int:
    """Ctrl-C; if the process is still there after a generous wait, kill it and fail."""
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise AssertionError("still running 120 s after SIGINT") from None


def _cleanup(proc: subprocess.Popen) -> None:
    """After a failed check: Ctrl-C (so that the command stops what it started), then kill."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# --- pixviz localize ---------------------------------------------------------------------------------------------
def test_localize_writes_poses_and_results(tiny_scene, tiny_ckpt, tmp_path):
    out = tmp_path / "results"
    proc = run_cli("localize", tiny_scene, tiny_ckpt, "--out", out, "--iterations", "500", check=True)
    scene = load_scene(tiny_scene)
    names = scene.test_names
    rows = _check_results(out, names)
    n_ok = sum(r["status"] == "ok" for r in rows)
    assert f"localize: {n_ok}/{len(names)} localized -> {out}" in proc.stdout
    assert n_ok >= 1  # the untrained network still gives a (wrong) pose for most images: the pose lines are checked
    for r in rows:  # the settings used are in every row, the flag given included
        assert r["select"]["strategy"] == "pixselect" and r["pnp"]["backend"] == "poselib"
        assert r["pnp"]["iterations"] == 500 and r["pnp"]["reproj_threshold"] == 16.0  # a cell strategy's own
        if r["status"] == "ok":
            # (not n_inliers >= 4: the opencv backend, given, recounts inliers after its LM refinement)
            assert r["n_keypoints"] >= 4 and 0 <= r["n_inliers"] <= r["n_keypoints"]
            assert math.isfinite(r["t_err"]) and math.isfinite(r["r_err_deg"])
            gt = scene.pose(r["name"])
            assert r["gt_pose"]["qvec"] == pytest.approx(gt.qvec.tolist(), abs=1e-9)
            assert r["gt_pose"]["tvec"] == pytest.approx(gt.t.tolist(), abs=1e-9)


# --- pixviz bench --json -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_bench_json_reduced(tiny_scene, tiny_ckpt):
    proc = run_cli("bench", "--json", "--repeats", "1", "--max-queries", "1", "--networks", "tiny",
                   "--scene", tiny_scene, "--ckpt", tiny_ckpt, "--device", "cpu", check=True)
    b = json.loads(proc.stdout)
    from pixviz.core.pnp import BACKENDS
    from pixviz.runs.benchmark import NETWORK_HEIGHTS, PNP_COUNTS

    assert set(b["pnp_ms"]) == set(BACKENDS)
    for row in b["pnp_ms"].values():
        assert set(row) == {str(n) for n in PNP_COUNTS} and all(v > 0 for v in row.values())
    assert list(b["network_ms"]) == ["tiny"]  # --networks picks the configs
    assert set(b["network_ms"]["tiny"]) == {"params", *map(str, NETWORK_HEIGHTS)}
    assert b["network_ms"]["tiny"]["params"] > 0
    assert b["localize_ms_per_query"] > 0 and b["reselect_ms"] > 0
    assert b["localize"]["n_queries"] == 1 and b["localize_ms_per_query"] == b["localize"]["localize_ms_per_query"]
    matching = b["localize"]["matching"]  # the tiny scene has a mapping database: sift, its OpenCV twin, guided, ...
    assert list(matching) == ["sift", "sift_opencv", "guided", "guided_xfeat", "xfeat"]
    assert {"xfeat", "keypoints", "match", "pnp"} <= set(matching["xfeat"]["median_ms"])  # XFeat's own forward
    assert {"network", "keypoints", "candidates", "match"} <= set(matching["guided_xfeat"]["median_ms"])
    assert {"extract", "match", "pnp", "total"} <= set(matching["sift"]["median_ms"])
    assert {"network", "extract", "candidates", "match", "total"} <= set(matching["guided"]["median_ms"])
    assert matching["guided"]["median_ms"]["network"] > 0 and matching["guided"]["median_matches"] > 0
    bad = run_cli("bench", "--networks", "nope")
    assert bad.returncode == 2 and "nope" in bad.stderr and "Traceback" not in bad.stderr


# --- pixviz demo --preset tiny --no-serve ------------------------------------------------------------------------
def _snapshot(folder: Path) -> dict[str, int]:
    """Modification times of the scene's files, ``database.db`` included (the sift strategy reads it read-only)."""
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in sorted(folder.rglob("*"))}


@pytest.mark.slow
def test_demo_tiny_no_serve(tiny_scene, tiny_ckpt, tmp_path):
    """With the session's scene and checkpoint where :mod:`pixviz.runs.defaults` looks, the demo reuses them
    (no generation, no training) and prints the evaluation and the comparison, writes the results and the
    recording, and leaves the scene as it was."""
    from pixviz.core.checkpoint import load_checkpoint, save_checkpoint
    from pixviz.core.strategies import of_family
    from pixviz.rerun_log.readback import read_recording

    home = tmp_path / "home"
    env = {"PIXVIZ_HOME": str(home)}
    scene_link = home / "scenes" / "synth-tiny-seed0"  # defaults.scene_dir("tiny")
    scene_link.parent.mkdir(parents=True)
    scene_link.symlink_to(tiny_scene, target_is_directory=True)
    # defaults.ensure_checkpoint's cache: the session checkpoint's network, marked finished (a cached checkpoint
    # that is not finished is resumed, i.e. trained on).
    model, meta = load_checkpoint(tiny_ckpt)
    ckpt = save_checkpoint(home / "checkpoints" / "synth-tiny-seed0-tiny.pt", model,
                           scene_fingerprint=meta["scene_fingerprint"], finished=True)
    before = _snapshot(tiny_scene)

    proc = run_cli("demo", "--preset", "tiny", "--no-serve", "--device", "cpu", env=env, check=True)
    out = proc.stdout
    for made in ("demo: generating", "remaking it", "demo: training"):  # what ensure_scene/_checkpoint print
        assert made not in out, out
    runs = home / "runs" / "demo-tiny"
    assert f"demo: scene {scene_link}\n" in out and f"demo: checkpoint {ckpt}\n" in out
    assert f"demo: results {runs / 'results'}\n" in out
    assert f"demo: Rerun recording {runs / 'run.rrd'} " in out
    # where the time went: the wall time, then each stage (the scene was cached: no render, SIFT or matching)
    took = re.search(r"^demo: done after [\d.]+ (s|min \d+ s): (.*)$", out, re.M)
    assert took, out
    assert [p.split(" ")[0] for p in took.group(2).split(", ")] == ["scene", "checkpoint", "localize", "compare",
                                                                    "record"]
    assert _snapshot(tiny_scene) == before  # nothing else written into the scene

    names = load_scene(tiny_scene).test_names
    rows = _check_results(runs / "results", names)
    n_failed = sum(r["status"] != "ok" for r in rows)
    assert re.search(rf"^queries\s+{len(names)} \({n_failed} failed\)", out, re.M), out  # the evaluation
    # the comparison table: one row per strategy (sift too: the scene has its mapping database), and each
    # strategy's results folder
    sets = [*of_family("heatmap"), "sift"]
    headers = [line for line in out.splitlines() if line.startswith("strategy ")]
    assert len(headers) == 1 and "median t" in headers[0] and "5cm_5deg" in headers[0], out
    for s in sets:
        assert re.search(rf"^{s}\s", out, re.M), f"no {s} row in the comparison table"
        _check_results(runs / "compare" / s, names)
    assert "high vs low:" in out and "pixselect vs dense:" in out  # the paired claims
    # the demo's results are the comparison's pixselect run (one localizer, the same settings)
    assert [r["status"] for r in rows] == [r["status"] for r in _rows(runs / "compare" / "pixselect")]
    # the recording: every test query, with its default blueprint, A = the results, B = dense
    c = read_recording(runs / "run.rrd")
    assert c.blueprints == 1
    assert c.steps("/world/query/gt/image", "EncodedImage:blob") == list(range(len(names)))
    dense = _rows(runs / "compare" / "dense")
    for i, r in enumerate(rows):
        assert c.at("/world/query/label", "Points3D:labels", i) == [r["name"]]
        assert c.at("/metrics/count/A/keypoints", "Scalars:scalars", i) == [r["n_keypoints"]]
        assert c.at("/metrics/count/B/keypoints", "Scalars:scalars", i) == [dense[i]["n_keypoints"]]


# --- python app.py SCENE CKPT --port P ---------------------------------------------------------------------------
def test_app_py_serves_the_viewer_on_loopback(tiny_scene, tiny_ckpt, tmp_path):
    port = free_port()
    args = [sys.executable, str(ROOT / "app.py"), str(tiny_scene), str(tiny_ckpt), "--port", str(port),
            "--device", "cpu", "--export-dir", str(tmp_path / "exports")]
    proc, _out, err = _start(args, tmp_path, "app")
    try:
        m = _wait_for(r"pixviz view: open http://127\.0\.0\.1:(\d+) ", err, proc)
        port = int(m.group(1))  # the next free one if the picked port was taken meanwhile
        page = _get(f"http://127.0.0.1:{port}/", proc)
        assert b"<title>Viser</title>" in page
        assert listening_addresses(port) == {LOOPBACK}  # 127.0.0.1 only, nothing else
        rc = _stop(proc)
    finally:
        _cleanup(proc)
    log = err.read_text()
    assert rc == 0, log
    assert "pixviz view: stopping" in log and "Traceback" not in log, log
    assert not listening_addresses(port)


# --- pixviz record SCENE CKPT -o RUN.rrd --serve -----------------------------------------------------------------
def _rerun_servers(web_port: int) -> list[int]:
    """Pids of processes whose command line serves ``--web-viewer-port web_port``."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"--web-viewer-port" in argv and str(web_port).encode() in argv:
            pids.append(int(d.name))
    return pids


def test_record_serve_web_viewer_on_loopback(tiny_scene, tiny_ckpt, tmp_path):
    rrd = tmp_path / "run.rrd"
    args = [sys.executable, "-m", "pixviz", "record", str(tiny_scene), str(tiny_ckpt), "-o", str(rrd), "--limit", "2",
            "--device", "cpu", "--serve"]
    proc, out, _err = _start(args, tmp_path, "record")
    web_port, leftover = None, []
    try:
        m = _wait_for(r"rerun web viewer: (http://127\.0\.0\.1:(\d+)/\?url=\S*127\.0\.0\.1%3A(\d+)\S*)", out, proc)
        web_port, grpc_port = int(m.group(2)), int(m.group(3))
        assert "record: 2 queries" in out.read_text() and rrd.is_file()  # written before serving
        page = _get(f"http://127.0.0.1:{web_port}/", proc)
        assert b"<title>Rerun Viewer</title>" in page
        for port in (web_port, grpc_port):
            assert listening_addresses(port) == {LOOPBACK}, port
        assert _rerun_servers(web_port)
        rc = _stop(proc)
    finally:
        _cleanup(proc)
        if web_port is not None:  # whatever went wrong, no web viewer of this test is left behind
            leftover = _rerun_servers(web_port)
            for pid in leftover:
                os.kill(pid, signal.SIGKILL)
    assert not leftover, "the rerun web viewer outlived `pixviz record --serve`"
    assert rc == 0, (tmp_path / "record.err").read_text()
    assert not listening_addresses(web_port) and not listening_addresses(grpc_port)
