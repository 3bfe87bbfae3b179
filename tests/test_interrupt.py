"""Interruption: a training run killed with SIGKILL leaves a loadable checkpoint, and --resume finishes it; a
`pixviz localize` killed mid-split leaves the previous results whole, and its re-run writes whole files."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import time

from pixviz.core.checkpoint import read_checkpoint

from .helpers import run_cli


def test_sigkill_during_training_then_resume(tiny_scene, tmp_path):
    ckpt = tmp_path / "tiny.ckpt"
    args = [sys.executable, "-m", "pixviz", "train", str(tiny_scene), "--out", str(ckpt), "--config", "tiny",
            "--iters-3d", "50", "--iters-joint", "50", "--checkpoint-every", "10", "--num-threads", "1"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "PIXVIZ_PROGRESS": "0"})
    try:
        killed_at = None
        for _ in range(1200):  # poll until a checkpoint past iteration 30 exists (bounded count, not a time check)
            if proc.poll() is not None:
                break
            if ckpt.is_file():
                try:
                    it = read_checkpoint(ckpt)["iteration"]
                except Exception:  # noqa: BLE001 - must never happen: the file is replaced atomically
                    raise AssertionError("a half-written checkpoint was visible") from None
                if it >= 30:
                    proc.send_signal(signal.SIGKILL)
                    killed_at = it
                    break
            time.sleep(0.1)
    finally:
        proc.kill()
        proc.wait()
    assert killed_at is not None, "training ended before it could be killed"
    left = read_checkpoint(ckpt)  # what the kill left loads
    assert not left["finished"] and 30 <= left["iteration"] < 100
    before = left["history"]
    assert before and before[-1]["iteration"] <= left["iteration"]
    proc = run_cli("train", tiny_scene, "--out", ckpt, "--config", "tiny", "--iters-3d", "50", "--iters-joint", "50",
                   "--resume", check=True)
    assert f"resuming {ckpt} at iteration {left['iteration']}" in proc.stderr  # not a restart from zero
    done = read_checkpoint(ckpt)
    assert done["finished"] and done["iteration"] == 100
    # the curve continues from where the kill left it: the rows before the kill, unchanged, then only later ones
    assert done["history"][:len(before)] == before
    after = [h["iteration"] for h in done["history"][len(before):]]
    assert after and after[0] > left["iteration"] and after == sorted(after) and after[-1] <= 100


def _whole_results(out, names):
    """Both files parse whole: a JSON row per test image in order, a `name qw qx qy qz tx ty tz` line (unit
    quaternion) per ok row and none other."""
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [r["name"] for r in rows] == names
    assert all(r["status"] == "ok" or r["status"].startswith("failed: ") for r in rows)
    poses = {}
    for line in (out / "poses.txt").read_text().splitlines():
        name, *values = line.split()
        v = [float(x) for x in values]
        assert len(v) == 7 and all(map(math.isfinite, v)) and math.isclose(math.hypot(*v[:4]), 1, abs_tol=1e-6)
        poses[name] = v
    assert list(poses) == [r["name"] for r in rows if r["status"] == "ok"]
    return rows


def test_sigkill_during_localize_keeps_the_previous_results_then_rerun(tiny_scene, tiny_ckpt, tmp_path):
    from pixviz.data.scene import load_scene

    names = load_scene(tiny_scene).test_names
    out = tmp_path / "results"
    # 5000 RANSAC iterations on all 192 cells make each image take a while, so that the kill below lands inside
    # the split (the results are written only after the last image); the progress bar tells how far it got.
    args = ["localize", str(tiny_scene), str(tiny_ckpt), "--out", str(out), "--select", "dense",
            "--iterations", "5000"]
    run_cli(*args, check=True)  # a previous run's files in the folder
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) == {"poses.txt", "results.jsonl"}
    previous = _whole_results(out, names)
    proc = subprocess.Popen([sys.executable, "-m", "pixviz", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env={**os.environ, "PIXVIZ_PROGRESS": "1"})
    seen, done = b"", 0
    try:
        for _ in range(100_000):  # reads of the progress bar until it shows an image done (bounded count)
            chunk = os.read(proc.stderr.fileno(), 4096)
            if not chunk:
                break
            seen += chunk
            counts = re.findall(rb"localize:.*?(\d+)/%d " % len(names), seen)
            done = int(counts[-1]) if counts else 0
            if done >= 1:
                proc.send_signal(signal.SIGKILL)
                break
    finally:
        proc.kill()
        proc.wait()
    stdout = proc.stdout.read().decode()
    assert 1 <= done < len(names) and proc.returncode == -signal.SIGKILL, (done, proc.returncode, seen[-500:])
    assert "localized" not in stdout  # killed before the end of the split
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # the previous files whole, nothing beside
    # The re-run of the killed command writes both files whole.
    proc = run_cli(*args, check=True)
    rows = _whole_results(out, names)
    assert f"localize: {sum(r['status'] == 'ok' for r in rows)}/{len(names)} localized" in proc.stdout
    assert all(r["pnp"]["iterations"] == 5000 for r in rows)
    assert [{k: v for k, v in r.items() if k != "timings"} for r in rows] == [  # the same results as before
        {k: v for k, v in r.items() if k != "timings"} for r in previous]
    assert sorted(p.name for p in out.iterdir()) == ["poses.txt", "results.jsonl"]


def test_localize_twice_gives_the_same_results(tiny_scene):
    """What a re-run of a killed `pixviz localize` relies on: the same inputs give the same results (in one
    process, fresh caches each time)."""
    import torch

    from pixviz.core.localizer import Localizer
    from pixviz.core.network import build_model
    from pixviz.core.pnp import PnPConfig
    from pixviz.core.selection import SelectConfig
    from pixviz.data.scene import load_scene
    from pixviz.runs.localize_split import localize_all

    torch.manual_seed(0)
    model = build_model("tiny").eval()
    scene = load_scene(tiny_scene)
    names = scene.test_names[:4]
    runs = []
    for _ in range(2):
        loc = Localizer(scene, model)  # a fresh process would start with no caches either
        rows = [r.to_json() for r in localize_all(loc, names, SelectConfig(strategy="dense"), PnPConfig())]
        runs.append([{k: v for k, v in row.items() if k != "timings"} for row in rows])
    assert runs[0] == runs[1]
