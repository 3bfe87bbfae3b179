"""Semantic statistics of synthetic scenes: where the SfM points land, class by class.

The point of the embedded scene is that SfM points fall mostly on facades while facades are well under half of
the pixels; :func:`semantic_shares` measures both over the train images.
"""

from __future__ import annotations

import numpy as np

from pixviz.data.scene import Scene


def point_classes(scene: Scene, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The class under each of image ``name``'s map observations.

    Returns:
        ``(class_ids_N, point3D_ids_N)``; observations outside the image are dropped.
    """
    uv, _xyz, ids = scene.observations(name)
    sem = scene.semantics(name)
    h, w = sem.shape
    # Pixel (row i, col j) covers [j, j + 1) x [i, i + 1) (centres at +0.5).
    col = np.floor(uv[:, 0]).astype(np.int64)
    row = np.floor(uv[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    return sem[row[inside], col[inside]], ids[inside]


def semantic_shares(scene: Scene) -> dict:
    """Per class, the share of SfM observations (over the train images) whose pixel falls on it, and the share of
    pixels.

    Returns:
        ``{"classes": [names in id order], "points": {name: share}, "pixels": {name: share}}``; shares in [0, 1]
        (all 0 when there is nothing to count).
    """
    classes = scene.semantic_classes
    ids = sorted(classes)
    n_cls = max(ids) + 1 if ids else 0
    pix = np.zeros(max(n_cls, 256), np.int64)
    pts = np.zeros(max(n_cls, 256), np.int64)
    for name in scene.train_names:
        sem = scene.semantics(name)
        pix += np.bincount(sem.ravel(), minlength=len(pix))[: len(pix)]
        cls, _ = point_classes(scene, name)
        pts += np.bincount(cls, minlength=len(pts))[: len(pts)]
    names = [classes[i]["name"] for i in ids]

    def shares(counts: np.ndarray) -> dict[str, float]:
        total = counts.sum()
        return {n: (float(counts[i] / total) if total else 0.0) for i, n in zip(ids, names)}

    return {"classes": names, "points": shares(pts), "pixels": shares(pix)}
