"""Patch alignment between posed views (pixviz.core.patch_align): a textured plane seen by two cameras, rendered
exactly, so that every point's true position in both views is known."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from pixviz.core import patch_align
from pixviz.core.sift import SiftMap
from pixviz.data.geometry import Pose, project

SIZE = 200
CAMERA = pycolmap.Camera(model="PINHOLE", width=SIZE, height=SIZE, params=[180.0, 180.0, SIZE / 2, SIZE / 2])
_rng = np.random.default_rng(0)
_BLOBS = np.hstack([_rng.uniform(-2, 2, (1500, 2)), _rng.uniform(0.03, 0.1, (1500, 1)), _rng.uniform(-1, 1, (1500, 1))])


def texture(XY_N2: np.ndarray) -> np.ndarray:
    """Grey levels on the plane Z = 0: a sum of Gaussian blobs (smooth, so the rendering is exact up to sampling)."""
    d2 = ((XY_N2[:, None, :] - _BLOBS[None, :, :2]) ** 2).sum(-1)
    return 128 + 60 * (np.exp(-d2 / (2 * _BLOBS[None, :, 2] ** 2)) * _BLOBS[None, :, 3]).sum(1)


def render(pose: Pose) -> np.ndarray:
    """The plane as ``pose`` sees it (float32 grey levels, pixel centres at +0.5)."""
    v, u = np.mgrid[0:SIZE, 0:SIZE] + 0.5
    ray = np.hstack([CAMERA.cam_from_img(np.stack([u.ravel(), v.ravel()], 1)), np.ones((SIZE * SIZE, 1))])
    d_world = ray @ pose.R  # R^T applied to each ray
    centre = pose.center
    s = -centre[2] / d_world[:, 2]
    return texture(centre[None, :2] + s[:, None] * d_world[:, :2]).reshape(SIZE, SIZE).astype(np.float32)


def look(eye, target=(0.0, 0.0, 0.0), roll_deg=0.0) -> Pose:
    p = Pose.look_at(np.array(eye, float), np.array(target, float), up=(0.0, 1.0, 0.0))
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    roll = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return Pose(roll @ p.R, roll @ p.t)


class Views:
    """Source views by id, as :func:`patch_align.warp_patches` reads them."""

    def __init__(self, by_id: dict) -> None:
        self.poses = {i: p for i, (p, _g) in by_id.items()}
        self._gray = {i: g for i, (_p, g) in by_id.items()}

    def camera(self, i):
        return CAMERA

    def gray(self, i):
        return self._gray[int(i)]


@pytest.fixture(scope="module")
def views():
    src, dst = look((0.0, -0.5, 4.0)), look((2.5, 0.5, 3.0), roll_deg=35.0)  # 40 deg apart, rolled, nearer
    X = np.array([[x, y, 0.0] for x in np.linspace(-0.6, 0.6, 5) for y in np.linspace(-0.6, 0.6, 5)])
    return src, dst, X, render(src), render(dst)


def test_a_warped_patch_finds_the_point_in_the_other_view(views):
    src, dst, X, g_src, g_dst = views
    uv_src, _ = project(CAMERA, src, X)
    uv_dst, _ = project(CAMERA, dst, X)
    start = uv_dst + np.random.default_rng(1).uniform(-2, 2, uv_dst.shape)  # a keypoint up to 2 px off
    conf = patch_align.AlignConfig()
    patches, centres, valid = patch_align.warp_patches(Views({0: (src, g_src)}), np.zeros(len(X), int), uv_src, X,
                                                       CAMERA, dst, conf.half)
    assert valid.all() and np.abs(centres - uv_dst).max() < 1e-6  # the plane through X: src's uv lands on X's
    got, ok = patch_align.align(g_dst, start, patches, valid, conf)
    assert ok.mean() > 0.9
    assert np.median(np.linalg.norm(got[ok] - uv_dst[ok], axis=1)) < 0.2
    assert np.median(np.linalg.norm(start - uv_dst, axis=1)) > 1.0
    # without the warp (the source patch as it is), the rolled, nearer view is not found as well
    plain = np.stack([patch_align._sample(g_src, u[None] + patch_align._grid(conf.half)[None], 2 * conf.half + 1)[0]
                      for u in uv_src])
    got_plain, ok_plain = patch_align.align(g_dst, start, plain, valid, conf)
    err_plain = np.linalg.norm(got_plain - uv_dst, axis=1)
    assert ok_plain.sum() < ok.sum() or np.median(err_plain[ok_plain]) > 0.3


def test_a_flat_patch_or_a_peak_on_the_search_border_leaves_the_keypoint_where_it_was(views):
    src, dst, X, g_src, g_dst = views
    uv_src, _ = project(CAMERA, src, X[:3])
    uv_dst, _ = project(CAMERA, dst, X[:3])
    conf = patch_align.AlignConfig(search=2)
    patches, _, valid = patch_align.warp_patches(Views({0: (src, g_src)}), np.zeros(3, int), uv_src, X[:3],
                                                 CAMERA, dst, conf.half)
    patches[0] = 100.0  # flat
    start = uv_dst.copy()
    start[1] += (5.0, 0.0)  # the true position beyond the search: the best is on its border
    got, ok = patch_align.align(g_dst, start, patches, valid, conf)
    assert list(ok) == [False, False, True]
    assert np.array_equal(got[:2], start[:2])


def test_map_observations_align_each_match_to_its_points_nearest_observation(views, monkeypatch):
    """Two observations of each point, in a far and a near view: the query's matches are aligned to the near one
    (the camera nearest its pose), and a point the map lacks keeps its position."""
    src, dst, X, g_src, g_dst = views
    far = look((-3.0, -3.0, 2.0))
    uv_src, _ = project(CAMERA, src, X)
    uv_far, _ = project(CAMERA, far, X)
    n = len(X)
    fmap = SiftMap(np.zeros((2 * n, 4), np.float32), np.tile(np.arange(n), 2), np.tile(X, (2, 1)),
                   np.repeat([1, 2], n), np.vstack([uv_src, uv_far]))

    class Scene:  # what TrainImages reads
        train_names = ["src", "far"]

        def image(self, name):
            return type("I", (), {"image_id": {"src": 1, "far": 2}[name]})

        def pose(self, name):
            return {"src": src, "far": far}[name]

        def camera(self, name):
            return CAMERA

    obs = patch_align.MapObservations(Scene(), fmap)
    monkeypatch.setattr(obs.train, "gray", lambda i: {1: g_src, 2: np.zeros_like(g_src)}[int(i)])
    assert list(obs.nearest(np.array([0, 3, 99]), dst.center)) == [0, 3, -1]
    uv_dst, _ = project(CAMERA, dst, X)
    start = uv_dst + 1.5
    ids = np.arange(n)
    ids[-1] = 99  # not in the map
    got = obs.align(g_dst, CAMERA, dst, start, X, ids)
    assert np.array_equal(got[-1], start[-1])
    assert np.median(np.linalg.norm(got[:-1] - uv_dst[:-1], axis=1)) < 0.2


@pytest.mark.parametrize("side", [21, 31])
def test_more_patches_than_opencvs_remap_takes_in_one_map_are_sampled_alike(side):
    """OpenCV's remap takes maps of fewer than SHRT_MAX = 32767 rows: 2000 windows are sampled in pieces (31 px
    windows: 1057 of them make exactly SHRT_MAX rows, which remap refuses)."""
    gray = np.random.default_rng(2).uniform(0, 255, (60, 80)).astype(np.float32)
    px = np.random.default_rng(3).uniform(2, 58, (2000, side * side, 2))
    whole = patch_align._sample(gray, px, side)
    assert whole.shape == (2000, side, side)
    assert np.array_equal(whole[-5:], patch_align._sample(gray, px[-5:], side))
