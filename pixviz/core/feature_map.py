"""The scene's map in XFeat's features: XFeat keypoints of the posed train images, matched and triangulated.

The scene's own map is SIFT's (``pixviz map``); a query's XFeat keypoints do not lie where SIFT's do, so XFeat
descriptors sampled at the SIFT map's observations matched badly (docs/guided.md). As hloc does with its own
features: XFeat's keypoints and descriptors in every train image (at the query's extraction height), mutual nearest
neighbours between the image pairs the poses choose (``pixviz map --matcher poses``), kept within a few pixels of
their epipolar lines (the poses are known), then pycolmap's triangulation with the poses held fixed and the same
filtering as the SIFT map (:func:`pixviz.data.sfm.triangulate_features`). Then, XFeat's keypoints being about half a
pixel off, each point's observations are aligned to one of them (the observation whose camera is nearest the mean
of its observers') by patches warped between the views (:mod:`pixviz.core.patch_align`), and the point is
triangulated again from those that align. Every observation keeps its keypoint's descriptor and its (aligned)
position; the matching reduces the descriptors to one per point (:func:`pixviz.core.guided.mean_descriptors`) or
uses all, and a query's matches are aligned to their point's observations the same way.

Built once per (scene, XFeat weights, height, settings) and cached as one ``.npz`` (:mod:`pixviz.data.feature_cache`)
in a folder the caller names (the localizer: ``$PIXVIZ_HOME/feature_maps``); never written into the scene.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pycolmap

from pixviz.core import patch_align
from pixviz.core.backbone import fingerprint
from pixviz.core.sift import SiftMap
from pixviz.core.xfeat import XFeatExtractor, detect, mutual_nearest
from pixviz.data import feature_cache
from pixviz.data.geometry import triangulate_dlt
from pixviz.data.sfm import MapConfig, epipolar_inliers, feature_pairs, triangulate_features
from pixviz.util import progress
from pixviz.util.atomic_io import atomic_write
from pixviz.util.errors import PixvizError


@dataclass(frozen=True)
class FeatureMapConfig:
    """How the XFeat map is made (part of its cache key)."""

    top_k: int = 2048  # keypoints per train image
    min_cossim: float = 0.82  # XFeat's own matcher's threshold
    max_epipolar_px: float = 1.0
    max_reproj_error: float = 1.5
    num_neighbors: int = 20  # image pairs: each train image with its nearest by pose (as `map --matcher poses`)
    max_view_angle: float = 60.0
    # XFeat's keypoints are less precise than SIFT's: short tracks and narrow angles left points far off
    min_track_length: int = 3
    min_tri_angle: float = 3.0
    align: bool = True  # observations aligned by warped patches, points triangulated again (module doc)


def cache_key(scene, height: int, conf: FeatureMapConfig) -> str:
    blob = json.dumps({"scene": scene.fingerprint(), "weights": fingerprint("xfeat"), "height": int(height),
                       "conf": asdict(conf), "align": asdict(patch_align.AlignConfig()) if conf.align else None,
                       "format": feature_cache.FORMAT}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def build(scene, extractor: XFeatExtractor, conf: FeatureMapConfig = FeatureMapConfig()
          ) -> tuple[SiftMap, pycolmap.Reconstruction]:
    """The XFeat map of ``scene``'s train images (module doc): every observation's descriptor, point id and xyz (in
    the reconstruction's image order, each image's observations in order), and the triangulated reconstruction."""
    names = scene.train_names
    kps, descs = {}, {}
    for name in progress.bar(names, desc="xfeat map: features", unit="img"):
        f = detect(extractor.maps(scene.load_rgb(name)), top_k=conf.top_k)
        kps[name], descs[name] = f.uv_F2, f.desc_FD
    map_conf = MapConfig(matcher="poses", num_neighbors=conf.num_neighbors, max_view_angle=conf.max_view_angle,
                         min_track_length=conf.min_track_length, min_tri_angle=conf.min_tri_angle,
                         max_reproj_error=conf.max_reproj_error)
    pairs = feature_pairs(scene, map_conf)
    matches = {}
    for a, b in progress.bar(pairs, desc="xfeat map: match", unit="pair"):
        m = mutual_nearest(descs[a], descs[b], min_cossim=conf.min_cossim)
        m = m[epipolar_inliers(scene, a, b, kps[a][m[:, 0]], kps[b][m[:, 1]], max_px=conf.max_epipolar_px)]
        if len(m):
            matches[a, b] = m
    with tempfile.TemporaryDirectory(prefix="pixviz-xfeat-map-") as tmp:
        tri = triangulate_features(scene, map_conf, kps, matches, Path(tmp))
    rows, pids, images, uvs = [], [], [], []
    for img in tri.images.values():
        idx = [k for k, p in enumerate(img.points2D) if p.has_point3D()]
        rows.append(descs[img.name][idx])
        pids.append(np.array([img.points2D[k].point3D_id for k in idx], np.int64))
        images.append(np.full(len(idx), img.image_id, np.int64))
        uvs.append(np.array([img.points2D[k].xy for k in idx], np.float64).reshape(-1, 2))
    if not rows or not sum(len(r) for r in rows):
        raise PixvizError("no XFeat point could be triangulated in the train images", path=scene.root)
    point_ids, image_ids, uv = np.concatenate(pids), np.concatenate(images), np.concatenate(uvs)
    xyz = np.array([tri.points3D[int(i)].xyz for i in point_ids])
    if conf.align:
        uv, xyz = align_observations(scene, image_ids, point_ids, uv, xyz, max_reproj_error=conf.max_reproj_error)
    return SiftMap(np.concatenate(rows).astype(np.float32), point_ids, xyz, image_ids, uv), tri


def align_observations(scene, image_ids_M: np.ndarray, point_ids_M: np.ndarray, uv_M2: np.ndarray, xyz_M3: np.ndarray,
                       *, max_reproj_error: float, conf: patch_align.AlignConfig | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Each point's observations aligned to its master's (the observation whose camera is nearest the mean of its
    observers'), and the point triangulated again from the master and those that aligned (kept where their median
    reprojection error stays under ``max_reproj_error``). Returns the rows' ``(uv_M2, xyz_M3)``."""
    conf = conf or patch_align.AlignConfig()
    train = patch_align.TrainImages(scene)
    poses = train.poses
    centre_M3 = np.array([poses[int(i)].center for i in image_ids_M])
    order = np.argsort(point_ids_M, kind="stable")
    groups = np.split(order, np.unique(point_ids_M[order], return_index=True)[1][1:])
    master_M = np.empty(len(point_ids_M), np.int64)
    for g in groups:
        master_M[g] = g[np.argmin(np.linalg.norm(centre_M3[g] - centre_M3[g].mean(0), axis=1))]
    uv = uv_M2.copy()
    aligned_M = master_M == np.arange(len(master_M))
    todo = np.flatnonzero(~aligned_M)
    for dst in progress.bar(np.unique(image_ids_M[todo]), desc="xfeat map: align", unit="img"):
        rows = todo[image_ids_M[todo] == dst]
        m = master_M[rows]
        patches, _, valid = patch_align.warp_patches(train, image_ids_M[m], uv_M2[m], xyz_M3[m], train.camera(dst),
                                                     poses[int(dst)], conf.half)
        dst_gray = train.gray(dst).astype(np.float32)
        uv[rows], aligned_M[rows] = patch_align.align(dst_gray, uv_M2[rows], patches, valid, conf)
    return uv, _triangulate_again(train, groups, image_ids_M, uv, aligned_M, xyz_M3, max_reproj_error)


def _triangulate_again(train: patch_align.TrainImages, groups: list[np.ndarray], image_ids_M: np.ndarray,
                       uv_M2: np.ndarray, use_M: np.ndarray, xyz_M3: np.ndarray, max_reproj_error: float) -> np.ndarray:
    """Each point by linear triangulation (DLT) from its rows in ``use_M`` (>= 2), where its median reprojection
    error stays under ``max_reproj_error`` and it lies in front of every camera; else as it was."""
    ray_M2 = np.zeros_like(uv_M2)
    focal_M = np.zeros(len(uv_M2))
    for i in np.unique(image_ids_M):
        rows = image_ids_M == i
        cam = train.camera(i)
        ray_M2[rows], focal_M[rows] = cam.cam_from_img(uv_M2[rows]), cam.mean_focal_length()
    P = {i: p.matrix[:3] for i, p in train.poses.items()}
    out = xyz_M3.copy()
    for g in groups:
        k = g[use_M[g]]
        if len(k) < 2:
            continue
        P_K34 = np.array([P[int(i)] for i in image_ids_M[k]])
        X = triangulate_dlt(P_K34[None], ray_M2[k][None])[0]
        if not np.isfinite(X).all():
            continue
        x_K3 = np.einsum("kij,j->ki", P_K34, np.append(X, 1.0))
        if (x_K3[:, 2] <= 0).any():
            continue
        err = np.linalg.norm(x_K3[:, :2] / x_K3[:, 2:] - ray_M2[k], axis=1) * focal_M[k]
        if np.median(err) < max_reproj_error:
            out[g] = X
    return out


def load_or_build(scene, extractor: XFeatExtractor, cache_dir: Path | None,
                  conf: FeatureMapConfig = FeatureMapConfig()) -> SiftMap:
    """The XFeat map from ``cache_dir`` when built before for this scene, weights, height and ``conf``; else
    built (with progress) and written there atomically (nothing written when ``cache_dir`` is None)."""
    name = feature_cache.PATTERN.replace("*", cache_key(scene, extractor.height, conf))
    path = None if cache_dir is None else Path(cache_dir) / name
    if path is not None and path.is_file():
        return SiftMap(*feature_cache.read(path))
    t0 = time.perf_counter()
    fmap, _ = build(scene, extractor, conf)
    # as the cache will give it back (float16), so that the run that builds the map matches the ones that read it
    fmap = SiftMap(fmap.descriptors_MD.astype(np.float16).astype(np.float32), fmap.point_ids_M, fmap.xyz_M3,
                   fmap.image_ids_M, fmap.uv_M2)
    print(f"xfeat map: {len(np.unique(fmap.point_ids_M)):,} points, {len(fmap.point_ids_M):,} observations "
          f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)  # stderr: beside the progress, not in --json
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: feature_cache.write(tmp, fmap.descriptors_MD, fmap.point_ids_M, fmap.xyz_M3,
                                                         fmap.image_ids_M, fmap.uv_M2,
                                                         scene_fingerprint=scene.fingerprint(),
                                                         height=extractor.height))
    return fmap
