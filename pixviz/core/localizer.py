"""One image in, one result out: network outputs (cached), keypoint selection, PnP-RANSAC, errors, diagnostics.

The network runs once per image; re-selection and re-running PnP with other settings reuse its outputs
(:class:`Localizer` keeps them), which is what makes the viewer's controls live. Results are kept too, by image and
settings: the demo's comparison and recording, and the viewer's split pass, ask for the same ones again.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import numpy as np
import pycolmap

from pixviz.core.backbone import XFeatBackbone
from pixviz.core.cell_align import align_cells
from pixviz.core.guided import CandidateIndex, heat_mask, match_guided, median_prior_error, radius
from pixviz.core.patch_align import MapObservations, TrainImages, to_gray
from pixviz.core.pnp import MIN_POINTS, PnPConfig, solve
from pixviz.core.prediction import Prediction
from pixviz.core.result import CELL_ALIGN, GUIDED_COUNTS, QueryGT, QueryResult, failed_result, solved_result
from pixviz.core.selection import SelectConfig, select
from pixviz.core.sift import MapMatcher, SiftMatcher, load_sift_map
from pixviz.core.strategies import KEYPOINT_PX, TABLE, available, features_of, pnp_for
from pixviz.data.geometry import project
from pixviz.data.images import ImageReadError
from pixviz.data.sfm import DATABASE_NAME
from pixviz.util.cpu_threads import ForwardThreads, quiet_blas
from pixviz.util.errors import PixvizError
from pixviz.util.home import feature_maps_dir
from pixviz.util.lru import LRUCache

_logger = logging.getLogger(__name__)


def localize_prediction(pred: Prediction, camera: pycolmap.Camera, sel: SelectConfig, pnp: PnPConfig, *,
                        name: str = "", gt: QueryGT | None = None) -> QueryResult:
    """Select keypoints on a prediction and estimate the pose; a failure is a result, never an exception."""
    gt = gt or QueryGT()
    t0 = time.perf_counter()
    heat = pred.heatmap_hw
    if sel.strategy in TABLE and TABLE[sel.strategy].needs_backbone:
        if pred.reliability_hw is None:
            return failed_result(name, sel, pnp, f"{sel.strategy} needs a network on the xfeat backbone",
                                 gt_pose=gt.pose)
        heat = pred.reliability_hw
    cells = select(heat, sel)
    uv = pred.uv_hw2.reshape(-1, 2)[cells].astype(np.float64)
    xyz = pred.coords_at(cells).astype(np.float64)  # a coordinate head runs on these cells only
    finite = np.isfinite(heat).all() and np.isfinite(xyz).all()
    scores = heat.ravel()[cells].astype(np.float64)
    if len(cells):  # keep only finite correspondences; non-finite ones are reported below when all are
        keep = np.isfinite(xyz).all(1) & np.isfinite(uv).all(1)
        cells, uv, xyz, scores = cells[keep], uv[keep], xyz[keep], scores[keep]
    t_select = (time.perf_counter() - t0) * 1e3
    return solved_result(name, sel, pnp, camera=camera, gt=gt, cells_N=cells, uv_N2=uv, xyz_N3=xyz, scores_N=scores,
                         timings={"network": pred.network_ms, "select": t_select},
                         failure="non-finite output" if not finite and not len(cells) else None)


_DEFAULT_SELECT = SelectConfig()
THREADS_EVERY = 10
MIN_ALIGNED = 12  # cells found in the train views, below which a query keeps its first pose
MAX_ALIGNED = 400  # first inliers searched in the train views at most: a bounded cost (dense has thousands)
QUERY_IMAGES = 2  # query images kept decoded: one query's stages, and the viewer's A/B pair, read each once


def _feature_key(name: str, sel: SelectConfig) -> tuple:
    """What a query's SIFT features depend on: the image, the extraction settings, the extractor (``sift``'s own,
    or the guided strategies'), and the heatmap threshold when only the kept keypoints are extracted (else None)."""
    if TABLE[sel.strategy].family == "classical":
        return name, sel.sift_max_size, sel.sift_first_octave, sel.sift_extractor, None
    return (name, sel.sift_max_size, sel.sift_first_octave, sel.guided_extractor,
            float(sel.guided_threshold) if sel.extracts_kept_only else None)


def _explained(pose, first: QueryResult, camera: pycolmap.Camera) -> np.ndarray:
    """Which of the network's coordinates ``pose`` reprojects within the first PnP's threshold of their cells."""
    uv_N2, _ = project(camera, pose, first.xyz_N3)
    with np.errstate(invalid="ignore"):
        return np.linalg.norm(uv_N2 - first.uv_N2, axis=1) <= first.pnp.reproj_threshold


def _explains(aligned: QueryResult, first: QueryResult, camera: pycolmap.Camera) -> bool:
    """Whether the aligned pose rests on >= MIN_ALIGNED cells and still explains the network's coordinates: at the
    first PnP's threshold, at least half as many of them as the first pose did (with few first inliers, cells
    aligned by a wrong pose can agree on a wronger one)."""
    if aligned.pose is None or aligned.n_inliers < MIN_ALIGNED:
        return False
    return 2 * int(_explained(aligned.pose, first, camera).sum()) >= first.n_inliers


class Localizer:
    """Localizes the images of a scene with a trained network, keeping each image's network outputs.

    Args:
        scene: The scene (cameras, GT poses, optional depth and semantics).
        model: A loaded PixSelect network (see :func:`pixviz.core.checkpoint.load_checkpoint`).
        device: Torch device string.
        cache_size: How many images' network outputs to keep.
        result_cache_size: How many results to keep (by image and settings: the demo's comparison and recording,
            and the viewer, ask for the same ones again).
        tune_threads: On the CPU, choose the torch threads from the cores other processes leave free (every
            ``THREADS_EVERY`` forwards; see :meth:`_tune_threads`).
        feature_maps: Where the scene's XFeat map is cached (:mod:`pixviz.core.feature_map`; default
            ``$PIXVIZ_HOME/feature_maps``).
    """

    def __init__(self, scene, model, *, device: str = "cpu", cache_size: int = 512, result_cache_size: int = 4096,
                 tune_threads: bool = True, feature_maps: Path | None = None) -> None:
        self.scene = scene
        self.model = model
        self.device = device
        self._cache: LRUCache[str, Prediction] = LRUCache(cache_size)
        self._gt: dict[str, QueryGT] = {}
        self._images: LRUCache[str, np.ndarray] = LRUCache(QUERY_IMAGES)
        self._sift = None
        self._sift_cache: LRUCache[tuple, dict] = LRUCache(cache_size)
        self._features: LRUCache[tuple, tuple] = LRUCache(cache_size)
        self._results: LRUCache[tuple, QueryResult] = LRUCache(result_cache_size)
        # None: a ForwardThreads made on the first CPU forward; False: leave torch's thread count alone
        self._threads: ForwardThreads | None | bool = None if tune_threads else False
        self._candidates: dict[tuple, CandidateIndex] = {}
        self._prior_error: float | None = None
        self._feature_maps = feature_maps
        self._xfeat: dict[int, object] = {}  # height -> XFeatExtractor
        self._xfeat_matchers: dict[int, MapMatcher] = {}  # height -> the XFeat map's matcher (its .map)
        self._map_observations: dict[int, MapObservations] = {}  # height -> the XFeat map's, to align matches to
        self._train_images: TrainImages | None = None
        quiet_blas()  # numpy's spinning BLAS threads slowed the next CPU forward 2-3x (see quiet_blas)

    @property
    def has_network(self) -> bool:
        """Whether :meth:`prediction` has network outputs to give (else only the ``sift`` strategy runs)."""
        return self.model is not None

    def strategies(self) -> list[str]:
        """The strategies this localizer can run: the heatmap ones need a network, ``sift`` a mapping database."""
        return available(network=self.has_network,
                         backbone=getattr(self.model, "backbone", None) is not None,  # (oracles have no model)
                         database=(self.scene.root / DATABASE_NAME).is_file())

    def prediction(self, name: str) -> Prediction:
        """The network outputs for ``name`` (computed once, kept for the last ``cache_size`` images)."""
        from pixviz.core.inference import predict  # lazy: pixviz.core.inference costs 2.5 s at import (measured)

        def compute() -> Prediction:
            self._tune_threads()
            return predict(self.model, self.query_rgb(name), device=self.device)

        return self._cache.get_or_compute(name, compute)

    def query_rgb(self, name: str) -> np.ndarray:
        """The query image as read: decoded once for the network, the features and the alignment (the last
        :data:`QUERY_IMAGES` kept; never its ground truth, which a user's query does not have)."""
        return self._images.get_or_compute(name, lambda: self.scene.load_rgb(name))

    def clear_caches(self) -> None:
        """Forget every query's network outputs, features, matches and results (what a benchmark starts each from)."""
        for cache in (self._images, self._cache, self._features, self._sift_cache, self._results):
            cache.clear()

    def _tune_threads(self) -> None:
        """On the CPU, the torch threads follow the cores other processes leave free (:class:`ForwardThreads`)."""
        if str(self.device) == "cpu" and self._threads is not False:
            self._threads = self._threads or ForwardThreads(THREADS_EVERY)
            self._threads.before_forward()

    def ground_truth(self, name: str) -> QueryGT:
        if name not in self._gt:
            s = self.scene
            self._gt[name] = QueryGT(
                pose=s.pose(name),
                depth_HW=s.depth(name) if s.has_depth else None,
                semantics_HW=s.semantics(name) if s.has_semantics else None,
                class_names={c: v["name"] for c, v in s.semantic_classes.items()},
                rgb_HW3=self.query_rgb(name),
            )
        return self._gt[name]

    def localize(self, name: str, sel: SelectConfig, pnp: PnPConfig) -> QueryResult:
        """Localize one image (the result kept for these settings; treat it as read-only); any error inside becomes
        a failed result, not kept (a query never takes the run down)."""
        hit = self._results.get((name, sel, pnp))
        if hit is not None:
            return hit
        try:
            r = self._localize(name, sel, pnp)
        except ImageReadError as e:
            return self._failed(name, sel, pnp, f"unreadable image ({e.message})")
        except PixvizError:
            raise  # a user error (no mapping database) concerns the whole run
        except Exception as e:
            _logger.exception("query %s", name)
            return self._failed(name, sel, pnp, f"{type(e).__name__}: {e}")
        self._results.put((name, sel, pnp), r)
        return r

    def cached(self, name: str, sel: SelectConfig, pnp: PnPConfig) -> QueryResult | None:
        """The kept result of ``name`` under these settings, or None."""
        return self._results.get((name, sel, pnp))

    def forget(self, name: str, sel: SelectConfig, pnp: PnPConfig) -> None:
        """Drop the kept result (the next :meth:`localize` computes it again, on the kept network outputs)."""
        self._results.pop((name, sel, pnp), None)

    def _localize(self, name: str, sel: SelectConfig, pnp: PnPConfig) -> QueryResult:
        family = TABLE[sel.strategy].family
        if family == "classical":
            return self._localize_sift(name, sel, pnp)
        if family == "matched":
            return self._localize_guided(name, sel, pnp)
        pred = self.prediction(name)
        r = localize_prediction(pred, self.scene.camera(name), sel, pnp, name=name, gt=self.ground_truth(name))
        return self.cells_aligned(name, sel, pnp, r) if sel.cell_align and r.pose is not None else r

    def _failed(self, name: str, sel: SelectConfig, pnp: PnPConfig, reason: str) -> QueryResult:
        return failed_result(name, sel, pnp, reason, gt_pose=self.scene.pose(name))

    @property
    def sift(self):
        """The SIFT matcher of the ``sift`` strategy (descriptors loaded from the mapping database once)."""
        if self._sift is None:
            self._sift = SiftMatcher(load_sift_map(self.scene))
        return self._sift

    def sift_features(self, name: str, sel: SelectConfig = _DEFAULT_SELECT) -> tuple[np.ndarray, np.ndarray, float]:
        """The query's SIFT keypoints (F, 2), descriptors (F, 128) and the extraction's ms (computed once per
        image and extraction setting: ``sift_extractor`` for ``sift``, ``guided_extractor`` for the guided ones)."""
        key = _feature_key(name, sel)
        extractor, threshold = key[-2:]

        def extract() -> tuple:
            rgb = self.query_rgb(name)
            pred = self.prediction(name) if threshold is not None else None  # the network first, outside the timing
            t0 = time.perf_counter()
            mask = None
            if pred is not None:
                mask = heat_mask(pred, threshold, rgb.shape[:2])
            uv, desc = self.sift.features(rgb, max_size=sel.sift_max_size, first_octave=sel.sift_first_octave,
                                          extractor=extractor, mask_HW=mask)
            return uv, desc, (time.perf_counter() - t0) * 1e3

        return self._features.get_or_compute(key, extract)

    def sift_matches(self, name: str, sel: SelectConfig = _DEFAULT_SELECT) -> dict:
        """The query's SIFT 2D-3D matches (computed once per image and extraction setting)."""
        def match() -> dict:
            uv, desc, extract_ms = self.sift_features(name, sel)
            return self.sift.match_features(uv, desc, extract_ms=extract_ms)

        return self._sift_cache.get_or_compute(_feature_key(name, sel), match)

    def xfeat_height(self, sel: SelectConfig) -> int:
        """XFeat's image height for this setting: ``xfeat_height``, else the network's input height on the xfeat
        backbone (its forward gives the maps), else :data:`pixviz.core.xfeat.DEFAULT_HEIGHT`."""
        from pixviz.core.xfeat import DEFAULT_HEIGHT  # lazy: pixviz.core.xfeat imports the inference module

        if sel.xfeat_height:
            return int(sel.xfeat_height)
        return self.model.conf.input_height if self._backbone() is not None else DEFAULT_HEIGHT

    def _backbone(self) -> XFeatBackbone | None:
        return getattr(self.model, "backbone", None)  # (oracles have no model)

    def xfeat_extractor(self, height: int):
        """XFeat on its own at ``height`` (the network's frozen backbone when it has one: the same weights)."""
        from pixviz.core.xfeat import XFeatExtractor  # lazy: pixviz.core.xfeat imports the inference module

        if height not in self._xfeat:
            shared = self._backbone() or next((x.backbone for x in self._xfeat.values()), None)
            self._xfeat[height] = XFeatExtractor(height=height, backbone=shared)
        return self._xfeat[height]

    def xfeat_features(self, name: str, sel: SelectConfig = _DEFAULT_SELECT) -> tuple[np.ndarray, np.ndarray, dict]:
        """The query's XFeat keypoints (F, 2), descriptors (F, 64: a :class:`pixviz.core.xfeat.LazyDescriptors`,
        sampled for the rows a strategy reads, in its match stage) and stage ms (``xfeat``: XFeat's own forward,
        absent when the network's gave the maps; ``keypoints``: the detection); once per image."""
        from pixviz.core.xfeat import detect  # lazy: pixviz.core.xfeat imports the inference module

        height = self.xfeat_height(sel)
        # the network's forward gives the maps when the strategy runs it anyway (and its time is counted there)
        from_network = (TABLE[sel.strategy].needs_network and self._backbone() is not None
                        and self.model.conf.input_height == height)

        def extract() -> tuple:
            stages = {}
            if from_network:
                maps = self.prediction(name).backbone_maps
            else:
                rgb = self.query_rgb(name)
                t0 = time.perf_counter()
                maps = self.xfeat_extractor(height).maps(rgb)
                stages["xfeat"] = (time.perf_counter() - t0) * 1e3
            f = detect(maps, describe=False)  # the strategy describes the keypoints it keeps (its match stage)
            return f.uv_F2, f.desc_FD, {**stages, "keypoints": f.ms}

        return self._features.get_or_compute((name, "xfeat", height, from_network), extract)

    def query_features(self, name: str, sel: SelectConfig) -> tuple[np.ndarray, np.ndarray, dict]:
        """The keypoints, descriptors and stage ms a matched strategy uses (:func:`features_of` its setting)."""
        if features_of(sel) == "xfeat":
            return self.xfeat_features(name, sel)
        uv, desc, ms = self.sift_features(name, sel)
        return uv, desc, {"extract": ms}

    def xfeat_matcher(self, height: int) -> MapMatcher:
        """The matcher of the scene's XFeat map at ``height`` (the map: its ``.map``; built once and cached on disk:
        :mod:`pixviz.core.feature_map`)."""
        from pixviz.core import feature_map  # lazy: it imports pixviz.core.xfeat (the inference module)

        if height not in self._xfeat_matchers:
            cache = self._feature_maps if self._feature_maps is not None else feature_maps_dir()
            self._xfeat_matchers[height] = MapMatcher(
                feature_map.load_or_build(self.scene, self.xfeat_extractor(height), cache))
        return self._xfeat_matchers[height]

    def map_matcher(self, sel: SelectConfig) -> MapMatcher:
        """The matcher of the map ``sel``'s features are matched to (SIFT's from the database, or XFeat's)."""
        return self.xfeat_matcher(self.xfeat_height(sel)) if features_of(sel) == "xfeat" else self.sift

    def candidates(self, sel: SelectConfig = _DEFAULT_SELECT) -> CandidateIndex:
        """The map's points in a KD-tree for the ``guided`` strategies (once per map and descriptor setting)."""
        xfeat = features_of(sel) == "xfeat"
        key = ("xfeat", self.xfeat_height(sel)) if xfeat else ("sift",)
        key += (sel.guided_descriptors,)
        if key not in self._candidates:
            self._candidates[key] = CandidateIndex(self.map_matcher(sel).map, sel.guided_descriptors)
        return self._candidates[key]

    def prior_error(self) -> float:
        """:func:`pixviz.core.guided.median_prior_error` of this localizer's network (measured once)."""
        if self._prior_error is None:
            self._prior_error = median_prior_error(self.scene, self.prediction)
        return self._prior_error

    def guided_radius(self, sel: SelectConfig) -> float:
        """The candidates' radius (:func:`pixviz.core.guided.radius`: the setting, or the automatic one)."""
        return radius(sel.guided_radius, self.prior_error)

    def guided_matches(self, name: str, sel: SelectConfig):
        """:func:`pixviz.core.guided.match_guided` on the query (its network outputs and features cached)."""
        info = TABLE[sel.strategy]
        uv, desc, _stages = self.query_features(name, sel)
        pred = self.prediction(name) if info.needs_network else None
        return match_guided(pred, uv, desc, self.candidates(sel), self.map_matcher(sel), sel,
                            radius=self.guided_radius(sel) if info.prior else 0.0, heatmap=info.heat_filter,
                            prior=info.prior)

    def _localize_guided(self, name: str, sel: SelectConfig, pnp: PnPConfig) -> QueryResult:
        info = TABLE[sel.strategy]
        m = self.guided_matches(name, sel)
        uv_F2, _desc, stages = self.query_features(name, sel)
        kept_F = np.zeros(len(uv_F2), bool)
        kept_F[m.kept_K] = True
        uv_N2, stages = m.uv_N2, {**stages, **m.timings}
        if features_of(sel) == "xfeat" and sel.xfeat_align:
            uv_N2, stages["align"] = self._aligned(name, sel, pnp, m)
        r = self._from_matches(name, sel, pnp, uv_N2, m.xyz_N3, m.scores_N, m.feature_idx_N, stages,
                               network_ms=self.prediction(name).network_ms if info.needs_network else 0.0)
        r.diagnostics[GUIDED_COUNTS] = {"features": features_of(sel), "keypoints": len(uv_F2), "kept": len(m.kept_K),
                                        "with_candidates": m.n_with_candidates, "matches": len(m.uv_N2),
                                        "radius": self.guided_radius(sel) if info.prior else None}
        r.features = {"uv_F2": uv_F2, "kept_F": kept_F}
        return r

    def _aligned(self, name: str, sel: SelectConfig, pnp: PnPConfig, m) -> tuple[np.ndarray, float]:
        """The matches' query positions aligned to their points' observations (:mod:`pixviz.core.patch_align`; the
        pose from a first PnP on them), and the stage's ms (the first PnP included); as they were where it fails."""
        t0 = time.perf_counter()
        first = solve(m.uv_N2, m.xyz_N3, self.scene.camera(name), pnp_for(sel.strategy, pnp))
        if first.pose is None:
            return m.uv_N2, (time.perf_counter() - t0) * 1e3
        uv = self._observations(self.xfeat_height(sel)).align(
            self._query_gray(name), self.scene.camera(name), first.pose, m.uv_N2, m.xyz_N3, m.point_ids_N)
        return uv, (time.perf_counter() - t0) * 1e3

    def _observations(self, height: int) -> MapObservations:
        if height not in self._map_observations:
            self._map_observations[height] = MapObservations(self.scene, self.xfeat_matcher(height).map,
                                                             train=self.train_images)
        return self._map_observations[height]

    @property
    def train_images(self) -> TrainImages:
        """The scene's train images (grey levels read on first use), which the alignments search."""
        if self._train_images is None:
            self._train_images = TrainImages(self.scene)
        return self._train_images

    def _query_gray(self, name: str, gt: QueryGT | None = None) -> np.ndarray:
        """The query's grey levels (of ``gt``'s image when it has one), which the alignments search."""
        return to_gray(gt.rgb_HW3 if gt is not None and gt.rgb_HW3 is not None else self.query_rgb(name))

    def cells_aligned(self, name: str, sel: SelectConfig, pnp: PnPConfig, first: QueryResult, *,
                      gt: QueryGT | None = None) -> QueryResult:
        """``first``'s inlier cells (the :data:`MAX_ALIGNED` best-scored) found in the train views
        (:mod:`pixviz.core.cell_align`), then PnP again on those aligned, at the keypoints' threshold (unless the
        settings give one; the other cells count as outliers); ``sel.cell_align_passes`` times, each pass's cells
        those whose network coordinates the pose before explains. ``first`` itself where no pass's pose is to be trusted
        (fewer than :data:`MIN_ALIGNED` align, or it fails :func:`_explains`). The ``align`` stage's ms (recorded
        either way) include every PnP but the last kept. ``gt``: the query's image and what it is evaluated against
        (default :meth:`ground_truth`; ``QueryGT(rgb_HW3=image)`` costs what a user's query does)."""
        t0, camera = time.perf_counter(), self.scene.camera(name)
        gt = gt or self.ground_truth(name)
        gray, best, passes, kept = self._query_gray(name, gt), None, 0, None
        pose, inliers = first.pose, first.inlier_mask_N
        for _ in range(sel.cell_align_passes):
            r, counts = self._align_pass(name, sel, pnp, first, camera, gray, pose, inliers, gt)
            kept = kept or counts  # the counts of the pass whose pose is kept (the first pass's when none is)
            if r is None or not _explains(r, first, camera):
                break
            best, passes, kept = r, passes + 1, counts
            pose, inliers = r.pose, _explained(r.pose, first, camera)
        out = best or dataclasses.replace(first, timings=dict(first.timings), diagnostics=dict(first.diagnostics))
        ms = (time.perf_counter() - t0) * 1e3 + (first.timings["pnp"] - out.timings["pnp"] if best else 0.0)
        out.timings.update(select=first.timings["select"] + ms, align=ms,
                           total=first.timings["network"] + first.timings["select"] + ms + out.timings["pnp"])
        out.diagnostics[CELL_ALIGN] = {**kept, "used": best is not None, "passes": passes}
        return out

    def _align_pass(self, name: str, sel: SelectConfig, pnp: PnPConfig, first: QueryResult, camera: pycolmap.Camera,
                    gray: np.ndarray, pose, inliers_N: np.ndarray, gt: QueryGT) -> tuple[QueryResult | None, dict]:
        """One pass of :meth:`cells_aligned` from ``pose`` on the cells ``inliers_N``: the result (None where fewer
        than :data:`MIN_ALIGNED` align) and the counts."""
        k = np.flatnonzero(inliers_N)
        k = k[np.argsort(-first.scores_N[k], kind="stable")[:MAX_ALIGNED]]
        xyz = first.xyz_N3.copy()
        xyz[k], aligned = align_cells(self.train_images, gray, camera, pose, first.uv_N2[k], first.xyz_N3[k])
        counts = {"first_inliers": first.n_inliers, "aligned": int(aligned.sum())}
        if counts["aligned"] < MIN_ALIGNED:
            return None, counts
        use = np.zeros(len(xyz), bool)
        use[k[aligned]] = True
        final = pnp if pnp.reproj_threshold > 0 else dataclasses.replace(pnp, reproj_threshold=KEYPOINT_PX)
        r = solved_result(name, sel, final, camera=camera, gt=gt, cells_N=first.cells_N,
                          uv_N2=first.uv_N2, xyz_N3=xyz, scores_N=first.scores_N, use_N=use,
                          timings={"network": first.timings["network"], "select": first.timings["select"]})
        return r, counts

    def _localize_sift(self, name: str, sel: SelectConfig, pnp: PnPConfig) -> QueryResult:
        m = self.sift_matches(name, sel)
        return self._from_matches(name, sel, pnp, m["uv_N2"], m["xyz_N3"], m["scores_N"], m["feature_idx_N"],
                                  {"extract": m["extract_ms"], "match": m["match_ms"]})

    def _from_matches(self, name: str, sel: SelectConfig, pnp: PnPConfig, uv: np.ndarray, xyz: np.ndarray,
                      scores: np.ndarray, feature_idx: np.ndarray, stages: dict[str, float], *,
                      network_ms: float = 0.0) -> QueryResult:
        """PnP on 2D-3D matches (``sift``, ``guided``); ``stages``: the feature stages' ms (``select`` = their sum)."""
        return solved_result(name, sel, pnp, camera=self.scene.camera(name), gt=self.ground_truth(name),
                             cells_N=feature_idx, uv_N2=uv, xyz_N3=xyz, scores_N=scores,
                             timings={"network": network_ms, "select": sum(stages.values()), **stages},
                             failure="too few matches" if len(uv) < MIN_POINTS else None)
