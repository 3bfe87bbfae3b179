"""The file of a cached XFeat map (:mod:`pixviz.core.feature_map` builds it): one ``.npz`` per scene, weights, height
and settings, holding every observation's descriptor (float16), its point's id and xyz, its image's id and position, and the
scene's fingerprint and height it was made for. Numpy only, so that ``pixviz info`` lists the maps without loading torch."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pixviz.util.arrays import check_array, load_npz
from pixviz.util.errors import PixvizError

FORMAT = 2  # 2: each observation's image id and position (format 1 is built again: another cache key)
PATTERN = "xfeat-*.npz"


def write(path: Path, descriptors_MD: np.ndarray, point_ids_M: np.ndarray, xyz_M3: np.ndarray,
          image_ids_M: np.ndarray, uv_M2: np.ndarray, *, scene_fingerprint: str, height: int) -> None:
    with open(path, "wb") as fh:
        np.savez(fh, descriptors=descriptors_MD.astype(np.float16), point_ids=point_ids_M, xyz=xyz_M3,
                 image_ids=image_ids_M, uv=uv_M2, format=np.int64(FORMAT), scene=np.str_(scene_fingerprint),
                 height=np.int64(height))


def read(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(descriptors_MD float32, point_ids_M int64, xyz_M3 float64, image_ids_M int64, uv_M2 float64)``, checked
    in shape, type and finiteness."""
    z = load_npz(path)
    try:
        desc = check_array(z["descriptors"], path=path, name="descriptors", kinds="f", shape=(None, None))
        n = len(desc)
        ids = check_array(z["point_ids"], path=path, name="point_ids", kinds="iu", shape=(n,))
        xyz = check_array(z["xyz"], path=path, name="xyz", kinds="f", shape=(n, 3))
        images = check_array(z["image_ids"], path=path, name="image_ids", kinds="iu", shape=(n,))
        uv = check_array(z["uv"], path=path, name="uv", kinds="f", shape=(n, 2))
    except KeyError as e:
        raise PixvizError(f"not an XFeat map of this version (no {e.args[0]!r})", path=path) from None
    if not all(np.isfinite(a).all() for a in (xyz, desc, uv)):
        raise PixvizError("the XFeat map holds non-finite values", path=path)
    return (desc.astype(np.float32), ids.astype(np.int64), xyz.astype(np.float64), images.astype(np.int64),
            uv.astype(np.float64))


def cached_maps(scene, cache_dir: Path) -> list[dict]:
    """The XFeat maps of ``scene`` in ``cache_dir`` (what ``pixviz info`` lists): path, height, points,
    observations, MB on disk."""
    out = []
    for path in sorted(Path(cache_dir).glob(PATTERN)) if Path(cache_dir).is_dir() else []:
        try:
            with np.load(path, allow_pickle=False) as z:
                if "scene" not in z.files or str(z["scene"]) != scene.fingerprint():
                    continue
                ids = z["point_ids"]
                out.append({"path": str(path), "height": int(z["height"]), "n_points3D": int(len(np.unique(ids))),
                            "n_observations": int(len(ids)), "mb": path.stat().st_size / 1e6})
        except (OSError, ValueError, KeyError):
            continue  # another file, or one being written: not this scene's map
    return out
