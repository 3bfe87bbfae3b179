"""What ``pixviz train`` runs: the configuration chooses the recipe, end to end (:mod:`pixviz.train.loop`) or buffer
mapping (:mod:`pixviz.train.buffer_mapping`, which may train end to end first). The one entry for every caller."""

from __future__ import annotations

from pathlib import Path

from pixviz.core.network import NetConfig
from pixviz.train import buffer_mapping, loop
from pixviz.train.presets import TrainConfig


def main(conf: TrainConfig, scene_dir: Path, out: Path, *, resume: bool = False, on_step: loop.OnStep | None = None,
         net_conf: NetConfig | None = None) -> Path:
    """Map ``scene_dir`` into the checkpoint ``out``; returns ``out`` (see :func:`pixviz.train.loop.main` for the
    arguments; ``on_step`` is called by the end-to-end loop only)."""
    if conf.mapping == "buffer" or conf.backbone != "own":
        return buffer_mapping.main(conf, scene_dir, out, resume=resume, net_conf=net_conf)
    return loop.main(conf, scene_dir, out, resume=resume, on_step=on_step, net_conf=net_conf)
