"""``pixviz localize``: localize the test split of a scene with a trained checkpoint and write the results folder."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.inference import resolve_device
from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig
from pixviz.core.result import QueryResult
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import Scene, load_scene
from pixviz.runs.results import write_results
from pixviz.util import progress

_logger = logging.getLogger(__name__)


@dataclass
class LocalizeConfig:
    select: SelectConfig = field(default_factory=SelectConfig)
    pnp: PnPConfig = field(default_factory=PnPConfig)
    device: str = "auto"


def open_localizer(scene: Scene, ckpt: Path, *, device: str = "auto") -> Localizer:
    device = str(resolve_device(device))  # auto -> cuda or cpu; a clear error when CUDA is absent
    model, _meta = load_checkpoint(ckpt, scene=scene, device=device)
    return Localizer(scene, model, device=device)


def result_rows(results: list[QueryResult], scene: Scene) -> list[dict]:
    extent = scene.extent()
    return [{**r.to_json(), "scene_extent": extent} for r in results]


def localize_all(loc: Localizer, names: list[str], sel: SelectConfig, pnp: PnPConfig, *,
                 desc: str = "localize") -> list[QueryResult]:
    out = []
    with progress.bar(names, desc=desc, unit="img") as bar:
        for name in bar:
            r = loc.localize(name, sel, pnp)
            out.append(r)
            bar.set_postfix_str(f"{r.status[:24]} t={r.t_err:.3g}")
    return out


def main(conf: LocalizeConfig, scene_dir: Path, ckpt: Path, out: Path) -> Path:
    """Localize every test image; write ``OUT/poses.txt`` and ``OUT/results.jsonl``.

    Returns:
        The results folder.
    """
    scene = load_scene(scene_dir)
    loc = open_localizer(scene, ckpt, device=conf.device)
    results = localize_all(loc, scene.test_names, conf.select, conf.pnp)
    write_results(out, result_rows(results, scene))
    n_ok = sum(r.ok for r in results)
    print(f"localize: {n_ok}/{len(results)} localized -> {out}")
    return Path(out)
