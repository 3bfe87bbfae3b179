"""Probe: a query's time and error at other network input heights, alignment caps and views (bench's timing).

    .venv/bin/python examples/probes/speed_probe.py SCENE CKPT EVERY [height=480] [max_aligned=400] [views=4] ...
"""
from __future__ import annotations

import sys
import time

import numpy as np

import pixviz.core.cell_align as cell_align
import pixviz.core.localizer as localizer
from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.inference import predict
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.geometry import pose_error
from pixviz.data.scene import load_scene


def main() -> None:
    scene = load_scene(sys.argv[1])
    model, _ = load_checkpoint(sys.argv[2])
    every = int(sys.argv[3])
    kw = dict(a.split("=") for a in sys.argv[4:])
    if "height" in kw:
        model.conf = model.conf.replace(input_height=int(kw.pop("height")))
    localizer.MAX_ALIGNED = int(kw.pop("max_aligned", 400))
    sel_kw = {k[4:]: type(getattr(SelectConfig(), k[4:]))(kw.pop(k)) for k in list(kw) if k.startswith("sel_")}
    conf = cell_align.CellAlignConfig(**{k: type(getattr(cell_align.CellAlignConfig(), k))(v) for k, v in kw.items()})
    orig = cell_align.align_cells
    localizer.align_cells = lambda *a, **k: orig(*a[:6], conf)
    loc = localizer.Localizer(scene, model)
    sel, pnp = SelectConfig(**sel_kw), PnPConfig()
    names = scene.test_names[::every]
    predict(model, scene.load_rgb(names[0]))
    err, err1, ms, ms_net, ms1, used = [], [], [], [], [], []
    for name in names:
        rgb, cam = scene.load_rgb(name), scene.camera(name)
        loc.ground_truth(name)
        t0 = time.perf_counter()
        pred = predict(model, rgb)
        first = localizer.localize_prediction(pred, cam, sel, pnp)
        t1 = time.perf_counter()
        r = loc.cells_aligned(name, sel, pnp, first) if first.pose is not None else first
        ms.append((time.perf_counter() - t0) * 1e3)
        ms1.append((t1 - t0) * 1e3)
        ms_net.append(pred.network_ms)
        gt = scene.pose(name)
        err.append(pose_error(r.pose, gt)[0] if r.pose is not None else np.inf)
        err1.append(pose_error(first.pose, gt)[0] if first.pose is not None else np.inf)
        used.append(r.diagnostics.get("cell_align", {}).get("used", False))
    err = np.array(err)
    print(f"h {model.conf.input_height} max_aligned {localizer.MAX_ALIGNED} {conf} {sel_kw} n {len(names)}")
    print(f"  t_err median {np.median(err):.4f}  first {np.median(err1):.4f}  <10cm {np.mean(err < 0.1):.2f} "
          f"<50cm {np.mean(err < 0.5):.2f} used {np.mean(used):.2f} | ms {np.median(ms):.1f} "
          f"(first {np.median(ms1):.1f}, network {np.median(ms_net):.1f}) = {1000 / np.median(ms):.1f} q/s")


if __name__ == "__main__":
    main()
