"""Interruption: a training run killed with SIGKILL leaves a loadable checkpoint, and --resume finishes it."""

import os
import signal
import subprocess
import sys
import time

from pixviz.core.checkpoint import read_checkpoint

from .helpers import run_cli


def test_sigkill_during_training_then_resume(tiny_scene, tmp_path):
    ckpt = tmp_path / "tiny.ckpt"
    args = [sys.executable, "-m", "pixviz", "train", str(tiny_scene), "--out", str(ckpt), "--config", "tiny",
            "--iters-3d", "150", "--iters-joint", "150", "--checkpoint-every", "10", "--num-threads", "1"]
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
    assert not left["finished"] and 30 <= left["iteration"] < 300
    run_cli("train", tiny_scene, "--out", ckpt, "--config", "tiny", "--iters-3d", "150", "--iters-joint", "150",
            "--resume", check=True)
    done = read_checkpoint(ckpt)
    assert done["finished"] and done["iteration"] == 300
    its = [h["iteration"] for h in done["history"]]
    assert its == sorted(its) and its[-1] <= 300  # the curve continues from where the kill left it


def test_localize_rerun_gives_the_same_results(tiny_scene):
    """What a killed and re-run `pixviz localize` relies on: the same inputs give the same results."""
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
