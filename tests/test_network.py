"""The network's shapes, ranges and normalization, and the exact pixel mapping of prepare_image / predict."""

import numpy as np
import pytest
import torch

from pixviz.core.inference import cell_centers, input_size, predict, prepare_image
from pixviz.core.losses import sample_at
from pixviz.core.network import CONFIGS, NetConfig, PixSelectNet, count_parameters, get_config


@pytest.mark.parametrize("name", ["tiny", "cpu"])
def test_forward_shapes_and_ranges(name):
    conf = CONFIGS[name]
    torch.manual_seed(0)
    model = PixSelectNet(conf).eval()
    H, W = conf.input_height, conf.input_height * 4 // 3 // conf.output_stride * conf.output_stride
    with torch.no_grad():
        heat, coords = model(torch.rand(2, 3, H, W))
    s = conf.output_stride
    assert heat.shape == (2, 1, H // s, W // s) and coords.shape == (2, 3, H // s, W // s)
    assert heat.min() >= 0 and heat.max() <= 1
    assert torch.isfinite(coords).all()


def test_sizes_not_multiple_of_64_are_padded_and_cropped():
    model = PixSelectNet(CONFIGS["tiny"]).eval()
    with torch.no_grad():
        heat, coords = model(torch.rand(1, 3, 72, 200))
        _, coords_only = model(torch.rand(1, 3, 72, 200), with_heatmap=False)
    assert heat.shape == (1, 1, 9, 25) and coords.shape == (1, 3, 9, 25) and coords_only.shape == (1, 3, 9, 25)


def test_coordinates_are_in_the_scene_frame():
    torch.manual_seed(0)
    model = PixSelectNet(CONFIGS["tiny"]).eval()
    x = torch.rand(1, 3, 96, 128)
    with torch.no_grad():
        _, c0 = model(x)
        model.set_normalization([10.0, -5.0, 2.0], 3.0)
        _, c1 = model(x)
    expected = torch.tensor([10.0, -5.0, 2.0]).view(1, 3, 1, 1) + 3.0 * c0
    torch.testing.assert_close(c1, expected)
    assert "coord_mean" in model.state_dict() and "coord_scale" in model.state_dict()


def test_configs():
    assert set(CONFIGS) >= {"tiny", "cpu", "paper"}
    paper = CONFIGS["paper"]
    assert paper.encoder_widths == (64, 128, 256, 256, 512, 512, 512, 512, 1024, 1024)
    assert paper.output_stride == 2 and paper.input_height == 480
    assert CONFIGS["cpu"].output_stride == 8
    assert count_parameters(PixSelectNet(CONFIGS["tiny"])) < count_parameters(PixSelectNet(CONFIGS["cpu"]))
    d = CONFIGS["cpu"].to_dict()
    assert NetConfig.from_dict(d) == CONFIGS["cpu"] and isinstance(d["encoder_widths"], list)
    with pytest.raises(ValueError):
        get_config("huge")
    with pytest.raises(ValueError):
        CONFIGS["tiny"].replace(output_stride=3)


def test_prepare_image_sizes_and_factors():
    conf = CONFIGS["tiny"]  # height 96, stride 8
    rgb = np.zeros((300, 510, 3), np.uint8)
    prep = prepare_image(rgb, conf)
    # 510 * 96 / 300 = 163.2 -> 20 cells of 8 -> 160 px: the two axes get different factors.
    assert prep.size == (160, 96) == input_size(510, 300, conf)
    assert prep.scale_xy == pytest.approx((160 / 510, 96 / 300))
    assert prep.tensor().shape == (3, 96, 160) and prep.tensor().dtype == torch.float32


def test_resize_follows_the_half_pixel_convention():
    """A bright blob at original pixel (u, v) lands at (sx * u, sy * v) in the network input."""
    conf = CONFIGS["tiny"]
    H, W = 300, 510
    u0, v0 = 201.5, 103.5  # the centre of pixel (201, 103)
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    blob = np.exp(-((xx - u0) ** 2 + (yy - v0) ** 2) / (2 * 6.0**2))
    rgb = np.repeat((255 * blob)[..., None], 3, axis=2).astype(np.uint8)
    prep = prepare_image(rgb, conf)
    g = prep.rgb_hw3[..., 0].astype(np.float64)
    h, w = g.shape
    yi, xi = np.mgrid[0:h, 0:w] + 0.5
    cu, cv = (g * xi).sum() / g.sum(), (g * yi).sum() / g.sum()
    sx, sy = prep.scale_xy
    assert cu == pytest.approx(u0 * sx, abs=0.05) and cv == pytest.approx(v0 * sy, abs=0.05)


class _CellIndexNet(PixSelectNet):
    """Outputs, at cell (i, j), the coordinates (j, i, 0): a model whose coordinate output is known."""

    def forward(self, image_B3HW, *, with_heatmap=True):
        s = self.conf.output_stride
        h, w = -(-image_B3HW.shape[-2] // s), -(-image_B3HW.shape[-1] // s)
        jj, ii = torch.meshgrid(torch.arange(w, dtype=torch.float32), torch.arange(h, dtype=torch.float32),
                                indexing="xy")
        coords = torch.stack([jj, ii, torch.zeros_like(ii)])[None].expand(image_B3HW.shape[0], -1, -1, -1)
        heat = torch.full((image_B3HW.shape[0], 1, h, w), 0.5) if with_heatmap else None
        return heat, coords


def test_predict_maps_cells_to_original_pixels():
    conf = CONFIGS["tiny"]
    model = _CellIndexNet(conf).eval()
    rgb = np.zeros((300, 510, 3), np.uint8)
    pred = predict(model, rgb, device="cpu")
    assert pred.heatmap_hw.shape == (12, 20) and pred.heatmap_hw.dtype == np.float32
    assert pred.coords_hw3.shape == (12, 20, 3) and pred.coords_hw3.dtype == np.float32
    assert pred.uv_hw2.shape == (12, 20, 2) and pred.uv_hw2.dtype == np.float64
    sx, sy = 160 / 510, 96 / 300
    for i, j in [(0, 0), (11, 19), (5, 7)]:
        assert pred.coords_hw3[i, j, 0] == j and pred.coords_hw3[i, j, 1] == i
        # cell (i, j) covers input pixels [8j, 8j + 8): its centre is 8j + 4, i.e. (8j + 4) / sx originally
        assert pred.uv_hw2[i, j] == pytest.approx([(8 * j + 4) / sx, (8 * i + 4) / sy])
    assert pred.network_ms >= 0
    # the mapping spans the image symmetrically: first and last centres are equally far from the borders
    assert pred.uv_hw2[0, 0, 0] == pytest.approx(510 - pred.uv_hw2[0, -1, 0])
    assert pred.uv_hw2[0, 0, 1] == pytest.approx(300 - pred.uv_hw2[-1, 0, 1])


def test_training_reads_the_map_where_inference_places_it():
    """sample_at (training) at the cell centres of cell_centers (inference) returns the cells' values."""
    torch.manual_seed(0)
    m = torch.randn(1, 3, 5, 7)
    uv = torch.from_numpy(cell_centers(5, 7, 8).reshape(1, -1, 2).astype(np.float32))
    got = sample_at(m, uv, 8)[0].T.reshape(3, 5, 7)
    torch.testing.assert_close(got, m[0])
    # half-way between two cell centres: the mean of the two
    mid = sample_at(m, torch.tensor([[[8.0 * 2, 4.0]]]), 8)[0, 0]
    torch.testing.assert_close(mid, 0.5 * (m[0, :, 0, 1] + m[0, :, 0, 2]))
