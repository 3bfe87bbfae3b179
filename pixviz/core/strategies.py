"""The selection strategies, one entry each: what a strategy needs, which settings it reads, how it is labelled.

Everything that offers, checks, labels or dispatches a strategy reads :data:`TABLE`: the CLI's ``--select``
choices (:data:`Strategy`), the viewer's hints and the controls it enables, the Rerun and viewer labels, the
localizer's list and dispatch (by :attr:`StrategyInfo.family`), compare's default sets. A strategy's name is
written as a literal here only (``tests/test_strategies.py`` reads the sources); adding one is an entry here plus
its selection (:func:`pixviz.core.selection.select`) or matching function.

Families: ``heatmap`` (cells of the network's heatmap, :mod:`pixviz.core.selection`), ``backbone`` (cells of the
pretrained backbone's own map), ``classical`` (SIFT matched to the map, no network: :mod:`pixviz.core.sift`),
``matched`` (a query's keypoints and descriptors, SIFT's or XFeat's, matched to the map's points, with the network's
heatmap and coordinates as filter and prior where the entry says so: :mod:`pixviz.core.guided`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

Strategy = Literal["pixselect", "high", "low", "dense", "random", "sift", "guided", "guided_noheat", "guided_noprior",
                   "xfeat", "xfeat_rel"]
Family = Literal["heatmap", "backbone", "classical", "matched"]
Features = Literal["sift", "xfeat"]

PIXSELECT: Strategy = "pixselect"
HIGH: Strategy = "high"
LOW: Strategy = "low"
DENSE: Strategy = "dense"
RANDOM: Strategy = "random"
SIFT: Strategy = "sift"
GUIDED: Strategy = "guided"
GUIDED_NOHEAT: Strategy = "guided_noheat"
GUIDED_NOPRIOR: Strategy = "guided_noprior"
XFEAT: Strategy = "xfeat"
XFEAT_REL: Strategy = "xfeat_rel"

_SIFT_READS = ("sift_max_size", "sift_first_octave")
# RANSAC's inlier threshold (pixels) where the PnP settings leave it 0: matched keypoints are placed to a pixel, a
# network cell's coordinate is a metre off at 20 m (about 25 px here); 4 and 16 measured best of 4-24 px with
# PoseLib on the default scene and templeRing (docs/results.md, "PnP backend and threshold").
KEYPOINT_PX = 4.0
CELL_PX = 16.0


@dataclass(frozen=True)
class StrategyInfo:
    """One strategy.

    Attributes:
        name: What ``--select`` and the viewer call it.
        hint: One line for the viewer's dropdown.
        family: How it runs (see the module doc).
        reads: The :class:`~pixviz.core.selection.SelectConfig` fields it reads (the viewer enables their controls).
        label: A short description of a config with this strategy, e.g. ``pixselect T=0.5 nms=1 K=400``.
        heat_filter: matched: only the keypoints the heatmap keeps.
        prior: matched: to the map points near their predicted coordinates.
        features: matched: whose keypoints and descriptors (None: the ``guided_features`` setting's).
        ablation: Left out of compare's default sets (it takes one half of another strategy away).
    """

    name: Strategy
    hint: str
    family: Family
    reads: tuple[str, ...]
    label: Callable[[Any], str]
    heat_filter: bool = False
    prior: bool = False
    features: Features | None = None
    ablation: bool = False

    @property
    def needs_network(self) -> bool:
        """A PixSelect network (``xfeat`` runs XFeat alone without one)."""
        return self.family in ("heatmap", "backbone") or self.heat_filter or self.prior

    @property
    def needs_database(self) -> bool:
        """The scene's mapping database: the SIFT map's descriptors, or (XFeat's features) a scene that `pixviz map`
        made, whose posed train images the XFeat map is triangulated from."""
        return self.family in ("classical", "matched")

    @property
    def ransac_px(self) -> float:
        """RANSAC's inlier threshold when the PnP settings leave it to the strategy (network cells or keypoints)."""
        return CELL_PX if self.family in ("heatmap", "backbone") else KEYPOINT_PX

    @property
    def needs_backbone(self) -> bool:
        """A network on a pretrained backbone (its own maps)."""
        return self.family == "backbone"


def _guided_label(s) -> str:
    feats = "" if TABLE[s.strategy].features else f" {features_of(s)}"
    return f"{s.strategy}{feats}{_unaligned(s)} T={s.guided_threshold} K={s.guided_max_kps} " \
           f"r={s.guided_radius or 'auto'} ratio={s.guided_ratio}"


def aligns(s) -> bool:
    """Whether the strategy (a SelectConfig) aligns its correspondences by patches searched in the train views (the
    cells, or XFeat's matches): what reads the train images."""
    if TABLE[s.strategy].family in ("heatmap", "backbone"):
        return s.cell_align
    return features_of(s) == "xfeat" and s.xfeat_align


def _unaligned(s) -> str:
    """" unaligned" where the strategy aligns its correspondences by patches (the cells, or XFeat's matches) and the
    setting says not to; the cells' passes where more than one."""
    if TABLE[s.strategy].family in ("heatmap", "backbone"):
        return " unaligned" if not aligns(s) else f" aligned x{s.cell_align_passes}" if s.cell_align_passes > 1 else ""
    return " unaligned" if features_of(s) == "xfeat" and not s.xfeat_align else ""


_CELL_READS = ("cell_align", "cell_align_passes")


_GUIDED_READS = ("guided_features", "guided_descriptors", "guided_extractor", "xfeat_height", "xfeat_align",
                 *_SIFT_READS)
TABLE: dict[str, StrategyInfo] = {s.name: s for s in (
    StrategyInfo(PIXSELECT, "NMS maxima with score >= threshold, at most K (the method)", "heatmap",
                 ("threshold", "nms", "max_kps", *_CELL_READS),
                 lambda s: f"pixselect{_unaligned(s)} T={s.threshold} nms={s.nms} K={s.max_kps}"),
    StrategyInfo(HIGH, "top K NMS maxima with score > 0.7 (paper's set 1)", "heatmap",
                 ("nms", "max_kps", "high_threshold", *_CELL_READS),
                 lambda s: f"high{_unaligned(s)} >{s.high_threshold} K={s.max_kps}"),
    StrategyInfo(LOW, "K NMS-suppressed cells with scores around 0.4 (paper's set 2)", "heatmap",
                 ("nms", "max_kps", "low_score", "low_band", "seed", *_CELL_READS),
                 lambda s: f"low{_unaligned(s)} ~{s.low_score} K={s.max_kps}"),
    StrategyInfo(DENSE, "a uniform grid of 4800 cells (what DSAC*/ACE use)", "heatmap", ("dense_count", *_CELL_READS),
                 lambda s: f"dense{_unaligned(s)} {s.dense_count}"),
    StrategyInfo(RANDOM, "K random cells (a control)", "heatmap", ("max_kps", "seed", *_CELL_READS),
                 lambda s: f"random{_unaligned(s)} K={s.max_kps}"),
    StrategyInfo(SIFT, "SIFT matched to the map's descriptors (no network)", "classical", ("sift_extractor", *_SIFT_READS),
                 lambda s: "SIFT matched to the map"),
    StrategyInfo(GUIDED, "keypoints (SIFT's or XFeat's) the heatmap keeps, matched to map points near their predicted "
                 "coordinates",
                 "matched", ("guided_threshold", "guided_max_kps", "guided_extract", "guided_radius", "guided_ratio",
                            "guided_candidates", *_GUIDED_READS), _guided_label, heat_filter=True, prior=True),
    StrategyInfo(GUIDED_NOHEAT, "guided without the heatmap filter (every keypoint)", "matched",
                 ("guided_radius", "guided_ratio", "guided_candidates", *_GUIDED_READS), _guided_label,
                 prior=True, ablation=True),
    StrategyInfo(GUIDED_NOPRIOR, "guided without the coordinate prior (kept keypoints matched to the whole map)",
                 "matched", ("guided_threshold", "guided_max_kps", "guided_extract", *_GUIDED_READS), _guided_label,
                 heat_filter=True, ablation=True),
    StrategyInfo(XFEAT, "XFeat keypoints matched to the scene's XFeat map (no network): the learned analogue of sift",
                 "matched", ("xfeat_height", "xfeat_align"),
                 lambda s: f"xfeat{_unaligned(s)} h={s.xfeat_height or 'auto'}", features="xfeat", ablation=True),
    StrategyInfo(XFEAT_REL, "NMS maxima of XFeat's own reliability map, top K (no threshold): the heatmap head's "
                 "control", "backbone", ("nms", "max_kps", *_CELL_READS),
                 lambda s: f"xfeat_rel{_unaligned(s)} nms={s.nms} K={s.max_kps}"),
)}
STRATEGIES: tuple[str, ...] = tuple(TABLE)


def of_family(*families: Family) -> tuple[str, ...]:
    """The strategies of these families, in table order."""
    return tuple(n for n, s in TABLE.items() if s.family in families)


def available(*, network: bool, backbone: bool, database: bool) -> list[str]:
    """The strategies a localizer with these inputs can run, in table order."""
    return [n for n, s in TABLE.items()
            if (network or not s.needs_network) and (backbone or not s.needs_backbone)
            and (database or not s.needs_database)]


def pnp_for(strategy: str, pnp):
    """``pnp`` (a :class:`~pixviz.core.pnp.PnPConfig`) with a threshold of 0 replaced by the strategy's own."""
    if pnp.reproj_threshold > 0 or strategy not in TABLE:
        return pnp
    return dataclasses.replace(pnp, reproj_threshold=TABLE[strategy].ransac_px)


def features_of(sel) -> Features:
    """Whose keypoints a matched strategy uses: its entry's, else the ``guided_features`` setting's."""
    return TABLE[sel.strategy].features or sel.guided_features


def label(sel) -> str:
    """A short description of a selection config (its strategy's :attr:`StrategyInfo.label`)."""
    info = TABLE.get(sel.strategy)
    return info.label(sel) if info is not None else str(sel.strategy)


def default_comparison(strategy: str, offered: list[str] | tuple[str, ...] = STRATEGIES) -> str | None:
    """What a run of ``strategy`` is compared with when nobody says: ``dense`` (the learned selection against all
    cells), ``pixselect`` for ``dense`` itself; None when neither is offered."""
    for other in (DENSE, PIXSELECT):
        if other != strategy and other in offered:
            return other
    return None
