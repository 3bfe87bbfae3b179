"""A camera with lens distortion end to end: synthetic images rendered through SIMPLE_RADIAL (k1 = -0.15), then
mapping, training targets, the reprojection loss, training, PnP and the SIFT anchor, each against the same scene
rendered without distortion."""

from __future__ import annotations

import dataclasses

import numpy as np
import pycolmap
import pytest
import torch

from pixviz.core.localizer import localize_prediction
from pixviz.core.losses import reprojection_loss
from pixviz.core.network import CONFIGS
from pixviz.core.pnp import PnPConfig
from pixviz.core.prediction import Prediction
from pixviz.core.result import QueryGT
from pixviz.core.selection import SelectConfig
from pixviz.data.geometry import project
from pixviz.data.scene import load_scene
from pixviz.runs.comparison import run_compare
from pixviz.runs.localize_split import LocalizeConfig, open_localizer
from pixviz.synth import generate
from pixviz.synth.config import preset
from pixviz.train.coord_eval import cell_ground_truth, coord_errors
from pixviz.train.dataset import TrainingSet
from pixviz.train.mapping import main as train
from pixviz.train.presets import preset as train_preset

K1 = -0.15
STRIDE = 8


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """``{k1: (scene, checkpoint)}`` for k1 in (0, K1): the same small scene, mapped and trained (tiny config)."""
    out = {}
    for k1 in (0.0, K1):
        root = tmp_path_factory.mktemp(f"k{k1}")
        conf = preset("tiny", seed=0, distortion=k1, n_train_seqs=2, train_per_seq=10, n_test_seqs=1,
                      test_per_seq=6, supersample=2)
        scene_dir = generate.main(conf, root / "scene")
        ckpt = root / "tiny.ckpt"
        train(dataclasses.replace(train_preset("tiny"), iters_3d=200, iters_joint=100), scene_dir, ckpt)
        out[k1] = (load_scene(scene_dir), ckpt)
    return out


def test_scene_is_distorted_and_mapped_through_its_model(pair):
    scene, _ = pair[K1]
    name = scene.train_names[0]
    cam = scene.camera(name)
    assert cam.model.name == "SIMPLE_RADIAL" and cam.params[3] == pytest.approx(K1)
    assert scene.num_points3D > 0.8 * pair[0.0][0].num_points3D  # distortion costs the map few points
    uv, xyz, _ = scene.observations(name)
    uv_p, _ = project(cam, scene.pose(name), xyz)
    assert np.median(np.linalg.norm(uv_p - uv, axis=1)) < 0.5  # the map is consistent with the distorted model


def test_training_targets_and_reprojection_loss_undo_the_distortion(pair):
    scene, _ = pair[K1]
    data = TrainingSet(scene, CONFIGS["cpu"], scene.train_names[:4])  # 240 px input: full size here
    for im in data.images:
        xyz = torch.from_numpy(im.xyz_N3)[None]
        K = torch.from_numpy(im.K_33)[None]
        pose = torch.from_numpy(im.pose_44)[None]
        mask = torch.ones(1, len(im.xyz_N3), dtype=torch.bool)
        # The GT points reproject onto the undistorted keypoints under the pinhole K (what L_rep uses) ...
        rep = reprojection_loss(xyz, torch.from_numpy(im.uv_rep_N2)[None], K, pose, mask).item()
        # ... and would miss the observed (distorted) ones: the loss would teach wrong coordinates.
        raw = reprojection_loss(xyz, torch.from_numpy(im.uv_N2)[None], K, pose, mask).item()
        assert rep < 0.5, rep  # within the map's reprojection error
        assert raw > 5 * rep, (raw, rep)


def _oracle_prediction(scene, name):
    """Exact scene coordinates at the cell centres of a stride-8 grid, from the GT depth (NaN on the sky)."""
    cam = scene.camera(name)
    h, w = cam.height // STRIDE, cam.width // STRIDE
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    uv = np.stack([(jj + 0.5) * STRIDE, (ii + 0.5) * STRIDE], -1).reshape(-1, 2).astype(np.float64)
    xyz = cell_ground_truth(scene, name, uv)
    heat = np.isfinite(xyz).all(axis=1).astype(np.float32).reshape(h, w)
    return Prediction(heat, xyz.reshape(h, w, 3).astype(np.float32), uv.reshape(h, w, 2))


def test_pnp_on_exact_coordinates_recovers_distorted_poses(pair):
    scene, _ = pair[K1]
    cam0 = scene.camera(scene.test_names[0])
    pinhole = pycolmap.Camera(model="PINHOLE", width=cam0.width, height=cam0.height,
                              params=[cam0.params[0], cam0.params[0], cam0.params[1], cam0.params[2]])
    sel = SelectConfig(strategy="dense")
    errs, errs_pinhole = [], []
    for name in scene.test_names:
        pred = _oracle_prediction(scene, name)
        gt_pose = scene.pose(name)
        res = localize_prediction(pred, scene.camera(name), sel, PnPConfig(), gt=QueryGT(pose=gt_pose))
        assert res.ok, res.status
        errs.append(res.t_err)
        # the same correspondences solved as if the camera had no distortion
        res_p = localize_prediction(pred, pinhole, sel, PnPConfig(reproj_threshold=20.0), gt=QueryGT(pose=gt_pose))
        errs_pinhole.append(res_p.t_err)
    extent = scene.extent()
    # exact up to the depth read at the pixel holding the cell centre
    assert np.median(errs) < 1e-3 * extent, np.median(errs)
    assert np.median(errs_pinhole) > 10 * np.median(errs)


def test_training_and_sift_on_distorted_images_do_as_well_as_without(pair):
    coord, sift = {}, {}
    for k1, (scene, ckpt) in pair.items():
        loc = open_localizer(scene, ckpt, device="cpu")
        coord[k1] = coord_errors(loc.model, scene, scene.train_names, source="sfm").median
        res = run_compare(loc, LocalizeConfig(), ckpt, sets=["sift"])
        s = res["strategies"]["sift"]
        assert s["n_failed"] == 0
        sift[k1] = s["median_t_err"]
    # the network fits the distorted images' SfM points as well (same seed, same iterations)
    assert coord[K1] < 1.3 * coord[0.0], coord
    # and SIFT + PnP through the SIMPLE_RADIAL model localizes the distorted test images as well
    extent = pair[K1][0].extent()
    assert sift[K1] < 2 * sift[0.0] + 1e-3 * extent, sift
    assert sift[K1] < 5e-3 * extent, sift
