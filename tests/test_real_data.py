"""Real photos: mapping Internet images of Sacre-Coeur (each its own camera, sky, crowds) and localizing the test
image against that map with SIFT 2D-3D matching recovers its GT pose."""

import pytest

from pixviz.core.localizer import Localizer
from pixviz.core.pnp import BACKENDS, PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene

from .helpers import SACRE, run_cli


@pytest.fixture(scope="module")
def sacre_mapped(tmp_path_factory):
    out = tmp_path_factory.mktemp("sacre") / "mapped"
    proc = run_cli("map", SACRE, "--out", out, check=True)
    return load_scene(out), proc


def test_sacre_coeur_map_registers_points(sacre_mapped):
    scene, proc = sacre_mapped
    assert len(scene.train_names) == 9 and scene.test_names == ["71295362_4051449754.jpg"]
    assert len(scene.reconstruction.cameras) == 10  # every photo keeps its own camera
    assert scene.num_points3D > 300
    assert all(len(scene.observations(n)[0]) > 20 for n in scene.train_names)
    assert scene.reconstruction.compute_mean_reprojection_error() < 1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_sacre_coeur_test_image_recovers_gt_pose(sacre_mapped, backend):
    scene, _ = sacre_mapped
    loc = Localizer(scene, model=None)
    r = loc.localize(scene.test_names[0], SelectConfig(strategy="sift"), PnPConfig(backend=backend))
    assert r.ok, r.status
    assert r.n_inliers > 50
    assert r.r_err_deg < 0.5 and r.t_err < 0.005 * scene.extent()  # arbitrary scale: relative to the scene
