"""XFeat's features for structure from motion (``pixviz map --sfm incremental --features xfeat``), as hloc imports
its own: the images into the COLMAP database (one camera per :func:`pixviz.data.reconstruct.camera_groups` group),
XFeat's keypoints (:func:`pixviz.core.xfeat.detect`) written as its keypoints, mutual nearest neighbours of their
descriptors as each pair's matches, then pycolmap's geometric verification; the mapper runs on the database as on
SIFT's. XFeat runs on each image scaled to at most ``max_image_size`` on its long side (SIFT's setting)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap
from PIL import Image

from pixviz.core.backbone import XFeatBackbone
from pixviz.core.xfeat import XFeatExtractor, detect, mutual_nearest
from pixviz.util import progress

TOP_K = 4096  # keypoints per image (XFeat's detectAndCompute default)


@dataclass(frozen=True)
class XFeatImport:
    """What :func:`pixviz.data.reconstruct.reconstruct` calls instead of SIFT's extraction and matching."""

    name = "xfeat"
    max_image_size: int = 1600
    top_k: int = TOP_K
    min_cossim: float = 0.82  # XFeat's own matcher's threshold
    max_error: float = 4.0  # the two-view verification's RANSAC threshold (pixels)

    def extract(self, db: Path, image_dir: Path, groups: list[list[str]]) -> dict[str, np.ndarray]:
        """Images and XFeat keypoints into ``db``; each image's descriptors (float16, unit rows) by name."""
        pycolmap.Database.open(db).close()  # created: import_images wants it
        for group in groups:  # one call per group: pycolmap's SINGLE mode gives the group one camera
            pycolmap.import_images(db, image_dir, pycolmap.CameraMode.SINGLE, image_names=group)
        backbone, descs = XFeatBackbone(), {}
        database = pycolmap.Database.open(db)
        try:
            ids = {im.name: im.image_id for im in database.read_all_images()}
            for name in progress.bar([n for g in groups for n in g], desc="map: XFeat", unit="img"):
                with Image.open(image_dir / name) as im:
                    rgb = np.array(im.convert("RGB"))
                H, W = rgb.shape[:2]
                height = min(H, round(H * self.max_image_size / max(H, W)))
                f = detect(XFeatExtractor(height=height, backbone=backbone).maps(rgb), top_k=self.top_k)
                database.write_keypoints(ids[name], np.ascontiguousarray(f.uv_F2, np.float32))
                descs[name] = f.desc_FD.astype(np.float16)
        finally:
            database.close()
        return descs

    def match(self, db: Path, pairs: list[tuple[str, str]], descs: dict[str, np.ndarray], work: Path) -> None:
        """Mutual nearest neighbours of every pair into ``db``, then pycolmap's two-view verification."""
        database = pycolmap.Database.open(db)
        try:
            ids = {im.name: im.image_id for im in database.read_all_images()}
            for a, b in progress.bar(pairs, desc="map: match (XFeat)", unit="pair"):
                m = mutual_nearest(descs[a].astype(np.float32), descs[b].astype(np.float32),
                                   min_cossim=self.min_cossim)
                database.write_matches(ids[a], ids[b], np.ascontiguousarray(m, np.uint32).reshape(-1, 2))
        finally:
            database.close()
        pairs_txt = work / "pairs.txt"
        pairs_txt.write_text("".join(f"{a} {b}\n" for a, b in pairs))
        options = pycolmap.TwoViewGeometryOptions()
        options.ransac.max_error = self.max_error
        options.filter_stationary_matches = True
        pycolmap.verify_matches(db, pairs_txt, options)
