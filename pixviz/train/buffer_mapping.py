"""Buffer mapping end to end (``pixviz train --mapping buffer``): frozen network, pixel buffer, coordinate head.

1. The frozen network: ``encoder_from`` (a checkpoint, e.g. one trained on another scene), else the preset's
   network trained end to end into ``out`` first (:func:`pixviz.train.loop.main`; resumable as ever).
2. A network of the same shape plus a :class:`~pixviz.core.network.CoordHead` (``head_width`` ...), run at
   ``buffer_height``: everything but the head is copied from step 1 and frozen, the heatmap branch included.
3. :func:`~pixviz.train.pixel_buffer.build_buffer`, then :func:`~pixviz.train.head_fit.fit_head`; ``out`` is rewritten
   atomically with the head (stage ``head``), its curve appended to the end-to-end one, and the minutes of each
   phase in ``extra["mapping_minutes"]``. An interrupted head fit starts again from the buffer on ``--resume``.

Everything runs on ``conf.device`` (the buffer too, so that the head's batches are drawn where it is fitted).

With ``backbone="xfeat"`` step 1 is XFeat's pretrained CNN (nothing is trained end to end), and after the
coordinate head the heatmap head is fitted on the backbone's cached feature maps (:mod:`pixviz.train.heat_fit`).
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pixviz.core.checkpoint import check_scene, model_from_checkpoint, read_checkpoint, save_checkpoint
from pixviz.core.inference import resolve_device
from pixviz.core.network import CONFIGS, NetConfig, PixSelectNet, coord_head_macs
from pixviz.core.pnp import PnPConfig
from pixviz.core.strategies import DENSE, PIXSELECT
from pixviz.data.scene import load_scene
from pixviz.train import loop
from pixviz.train.coord_eval import scene_coord_error
from pixviz.train.dataset import TrainingSet
from pixviz.train.head_fit import fit_head
from pixviz.train.heat_fit import build_heat_cache, fit_heatmap
from pixviz.train.pixel_buffer import build_buffer
from pixviz.train.presets import TrainConfig
from pixviz.util.errors import PixvizError

_logger = logging.getLogger(__name__)


# `head_iters 0` / `heat_iters 0`: (passes over the buffer's rows or the cached views, least work, most work), the work
# counted in samples times their cost (`auto_steps`), so that neither the batch nor the head's shape alone changes the
# minutes. The head's cost is its multiply-adds per row (a step's time on a CPU is proportional to them:
# docs/mapping.md, H1-H3); the bounds are the `cpu` preset's head (512 x 3 on 1152 inputs) in 3000-6000 steps of
# 2048 rows: 6000 on the default scene's 2.3 M rows (B36), 3000 on templeRing's 0.27 M (B38); the heatmap's 1500 /
# 600 steps of 8 views there (docs/mapping.md).
_PRESET_HEAD_MACS = coord_head_macs(1152, 512, 3)
HEAD_STEPS = (16, 3000 * 2048 * _PRESET_HEAD_MACS, 6000 * 2048 * _PRESET_HEAD_MACS)
HEAT_STEPS = (20, 600 * 8, 1500 * 8)


def auto_steps(items: int, batch: int, rule: tuple[float, int, int], cost: int = 1) -> int:
    """Steps for ``rule[0]`` passes over ``items`` in batches of ``batch``, the work (samples x ``cost``) within
    ``[rule[1], rule[2]]``."""
    epochs, lo, hi = rule
    return max(1, round(min(max(epochs * items * cost, lo), hi) / (max(batch, 1) * cost)))


def _heads(conf: TrainConfig, net: NetConfig) -> NetConfig:
    """``net`` with the recipe's heads, at the recipe's input height (0: ``net``'s)."""
    return net.replace(head_width=conf.head_width, head_layers=conf.head_layers, head_patch=conf.head_patch,
                       head_dilation=conf.head_dilation, head_features=conf.head_features,
                       head_standardize=conf.head_standardize, heat_width=conf.heat_width,
                       input_height=conf.buffer_height or net.input_height)


def head_network(base: PixSelectNet, conf: TrainConfig) -> PixSelectNet:
    """``base``'s weights, frozen, plus a fresh coordinate head (the only trainable part)."""
    net_conf = _heads(conf, base.conf)
    torch.manual_seed(conf.seed)
    model = PixSelectNet(net_conf, base.coord_mean.clone(), float(base.coord_scale))
    state = {k: v for k, v in base.state_dict().items() if not k.startswith("coord_head.")}
    missing, unexpected = model.load_state_dict(state, strict=False)
    assert not unexpected and all(k.startswith("coord_head.") for k in missing), (missing, unexpected)
    for name, p in model.named_parameters():
        p.requires_grad_(name.startswith("coord_head."))
    return model


def _frozen_base(conf: TrainConfig, scene, scene_dir: Path, out: Path, resume: bool,
                 net_conf: NetConfig | None) -> tuple[PixSelectNet, dict, float]:
    """Step 1: the network to freeze, its checkpoint dict, and the minutes spent training it here."""
    if conf.encoder_from:
        src = Path(conf.encoder_from)
        data = read_checkpoint(src)
        if data.get("scene_fingerprint") != scene.fingerprint():
            _logger.warning("%s was trained on another scene: its heatmap branch is that scene's", src)
        return model_from_checkpoint(data, src), data, 0.0
    t0 = time.perf_counter()
    loop.main(dataclasses.replace(conf, mapping="end2end"), scene_dir, out, resume=resume, net_conf=net_conf)
    data = read_checkpoint(out)
    return model_from_checkpoint(data, out), data, (time.perf_counter() - t0) / 60.0


def probe(model: PixSelectNet, scene, names: list[str]) -> dict[str, float]:
    """Test scene-coordinate error at SfM pixels and median pose error (pixselect, dense; default settings) on
    ``names``: a point of the training curve."""
    from pixviz.core.localizer import Localizer  # lazy: pixviz.core.localizer costs 772 ms at import (measured)
    from pixviz.core.selection import SelectConfig  # lazy: pixviz.core.selection costs 583 ms at import (measured)

    was_training = model.training
    model.eval()
    try:
        out = {"test_coord_err": scene_coord_error(model, scene, names)}
        loc = Localizer(scene, model, device=str(next(model.parameters()).device))
        for strategy in (PIXSELECT, DENSE):
            t = [loc.localize(n, SelectConfig(strategy=strategy), PnPConfig()).t_err for n in names]
            out[f"test_t_err_{strategy}"] = float(np.median(t))
    finally:
        model.train(was_training)
    return out


def main(conf: TrainConfig, scene_dir: Path, out: Path, *, resume: bool = False,
         net_conf: NetConfig | None = None) -> Path:
    """Map ``scene_dir`` into the checkpoint ``out`` (see the module doc); returns ``out``."""
    out = Path(out)
    scene = load_scene(scene_dir)
    if resume and out.is_file():
        ck = read_checkpoint(out)
        check_scene(ck, scene, out)
        made_on = dict(ck.get("net_config") or {}).get("backbone", "own")
        if made_on != conf.backbone:
            raise PixvizError(f"checkpoint was made with the {made_on} backbone, not {conf.backbone}: "
                              f"--resume needs the same (or another --out)", path=out)
        if ck.get("stage") == "head" and ck.get("finished"):
            print(f"pixviz train: {out} is mapped already (head fitted)", file=sys.stderr)
            return out
        if ck.get("stage") == "head" and conf.backbone == "own":  # the frozen network is in it: fit the head anew
            conf = dataclasses.replace(conf, encoder_from=str(out))
    torch.set_num_threads(conf.num_threads if conf.num_threads > 0 else max(1, torch.get_num_threads()))
    t0 = time.perf_counter()
    if conf.backbone != "own":  # nothing to train first: the heads on the pretrained backbone, built once
        net_conf = _heads(conf, CONFIGS[conf.backbone])
        data = TrainingSet(scene, net_conf)
        mean, scale = data.normalization()
        torch.manual_seed(conf.seed)
        model, base_ck, e2e_min = PixSelectNet(net_conf, torch.as_tensor(mean), scale), {}, 0.0
    else:
        base, base_ck, e2e_min = _frozen_base(conf, scene, scene_dir, out, resume, net_conf)
        model = head_network(base, conf)
        t0 = time.perf_counter()
        data = TrainingSet(scene, model.conf)
    device = resolve_device(conf.device)
    model.to(device)
    try:
        buf = build_buffer(model, data, scene, passes=conf.buffer_passes, cells=conf.buffer_cells,
                           aug=conf.augment_config(), seed=conf.seed, device=device).to(device)
    except ValueError as e:
        raise PixvizError(str(e)) from None
    buffer_min = (time.perf_counter() - t0) / 60.0
    print(f"pixviz train: buffer of {len(buf):,} pixels ({int(buf.has_xyz_N.sum()):,} at SfM points, "
          f"{buf.nbytes / 1e9:.2f} GB) in {buffer_min:.1f} min", file=sys.stderr)
    head_fit = conf.head_fit()
    if not head_fit.iters:
        steps = auto_steps(len(buf), head_fit.batch, HEAD_STEPS, model.coord_head.macs_per_row)
        head_fit = dataclasses.replace(head_fit, iters=steps)
    t1 = time.perf_counter()
    on_log = None
    if conf.head_eval_every > 0 and scene.has_depth and scene.test_names:
        names = scene.test_names[::4]

        def on_log(it: int, entry: dict) -> None:
            if it % conf.head_eval_every == 0 or it == head_fit.iters:
                entry.update(probe(model, scene, names))
                _logger.info("head %d: %s", it, entry)
                print(f"pixviz train: head step {it}: test coordinate error {entry['test_coord_err']:.3f}, "
                      f"median t pixselect {entry['test_t_err_pixselect']:.3f}, dense "
                      f"{entry['test_t_err_dense']:.3f} ({entry['minutes']:.1f} min)", file=sys.stderr)
    history = fit_head(model, buf, head_fit, on_log=on_log)
    head_min = history[-1]["minutes"] if history else (time.perf_counter() - t1) / 60.0
    del buf
    heat_min = 0.0
    if model.backbone is not None:
        t2 = time.perf_counter()
        cache = build_heat_cache(model, data, passes=conf.heat_passes, aug=conf.augment_config(), seed=conf.seed)
        heat_fit = conf.heat_fit()
        if not heat_fit.iters:
            heat_fit = dataclasses.replace(heat_fit, iters=auto_steps(len(cache), heat_fit.batch, HEAT_STEPS))
        history += fit_heatmap(model, cache, heat_fit)
        del cache
        heat_min = (time.perf_counter() - t2) / 60.0
        print(f"pixviz train: heatmap head fitted in {heat_min:.1f} min", file=sys.stderr)
    extra = dict(base_ck.get("extra") or {})
    minutes = dict(extra.get("mapping_minutes") or {})
    minutes.update({"end2end": e2e_min or minutes.get("end2end", 0.0), "buffer": buffer_min, "head": head_min,
                    "heatmap": heat_min})
    extra["mapping_minutes"] = minutes
    extra["encoder_from"] = conf.encoder_from
    save_checkpoint(out, model, scene_fingerprint=scene.fingerprint(), iteration=head_fit.iters, stage="head",
                    finished=True, train_config=dataclasses.asdict(conf),
                    history=list(base_ck.get("history") or []) + history, scene_root=str(scene.root), extra=extra)
    return out
