"""klane.vis.panels and the explain figures: titled panels with a lane legend, a heat colour map that shares no
lane colour, colour bars, and camera pictures as (much smaller) JPEG."""

from __future__ import annotations

import io
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from klane import labels
from klane.constants import LANE_COLOURS
from klane.explain import pictures as vis_explain
from klane.io import Calibration
from klane.vis import jpeg_bytes, png_bytes, save_jpeg
from klane.vis.panels import (
    HEAT_CMAP,
    NO_CLASS_COLOUR,
    lane_legend,
    prediction_picture,
    reading_bev,
    render_camera_pair,
    render_prediction_bev,
    training_curve,
)

LANES = np.asarray(LANE_COLOURS, np.float64)  # (6, 3)


def _near(rgb: np.ndarray, colours: np.ndarray, distance: float) -> np.ndarray:
    """(H, W) bool: pixels within ``distance`` (RGB, Euclidean) of any of ``colours``."""
    diff = rgb[..., None, :].astype(np.float64) - colours[None, None]
    return (np.sqrt((diff**2).sum(-1)) < distance).any(-1)


def _label():
    return labels.rasterize_polylines({2: [[0, 1.8], [46, 1.6]], 3: [[0, -1.8], [46, -1.9]]})


def _prediction(label):
    grid = labels.grid_of(label)
    conf = (grid != 255).astype(np.float32) * 0.9
    cls = grid.copy()
    cls[:40][cls[:40] == 3] = 255  # lane cells found whose class is background: drawn in NO_CLASS_COLOUR
    return conf, cls


def test_heat_colour_map_shares_no_lane_colour():
    samples = HEAT_CMAP(np.linspace(0.0, 1.0, 256))[:, :3] * 255  # (256, 3)
    assert not _near(samples[None], LANES, 100.0).any()
    assert tuple(np.rint(HEAT_CMAP(0.0)[:3])) == (0, 0, 0) and tuple(np.rint(HEAT_CMAP(1.0)[:3])) == (1, 1, 1)


def test_lane_legend_names_every_lane_and_the_extras():
    handles = lane_legend([("lane cell, no class", NO_CLASS_COLOUR)])
    assert [h.get_label() for h in handles] == [f"lane {i}" for i in range(6)] + ["lane cell, no class"]
    np.testing.assert_allclose(handles[3].get_facecolor()[:3], np.asarray(LANE_COLOURS[3]) / 255)


@pytest.mark.slow  # ~0.7 s
def test_prediction_bev_has_three_titled_panels_and_a_legend():
    label = _label()
    conf, cls = _prediction(label)
    bev = reading_bev(np.zeros((1152, 576, 3), np.uint8))  # no point: all white
    picture = render_prediction_bev(bev, label, conf, cls)
    assert picture.dtype == np.uint8 and picture.shape[1] >= 3 * 576 and picture.shape[0] > 1152
    yellow = (picture == LANE_COLOURS[2]).all(-1) | _near(picture, LANES[2:3], 60)
    assert yellow.any()
    no_class = prediction_picture(bev, conf, cls)
    cells = int(((labels.grid_of(label) == 3) & (cls == 255)).sum())
    assert cells > 0 and (no_class == NO_CLASS_COLOUR).all(-1).sum() == cells * 8 * 4  # 8 x 4 pixels a cell
    assert (picture > 225).all(-1).mean() > 0.5  # a white page, not a black one


def test_the_reading_bev_is_white_with_grey_returns_and_no_lane_colour():
    view = np.zeros((4, 4, 3), np.uint8)
    view[0, 0] = (20, 20, 20)  # asphalt (tool view: faint grey)
    view[1, 1] = (0, 255, 0)  # bright paint (tool view: green, lane 3's colour)
    view[2, 2] = (100, 0, 0)  # mid intensity (tool view: red, lane 0's colour)
    out = reading_bev(view)
    assert (out[..., 0] == out[..., 1]).all() and (out[..., 1] == out[..., 2]).all()  # greys only
    assert out[3, 3, 0] == 255 and out[0, 0, 0] > out[2, 2, 0] > out[1, 1, 0] == 0  # paint darkest


def test_explain_and_the_demo_draw_a_prediction_by_one_rule():
    """klane explain's prediction panel shows the same cells as the demo's picture of the frame: lane cells whose
    class is background are drawn (they were left out by explain)."""
    label = _label()
    conf, cls = _prediction(label)
    bev = reading_bev(np.zeros((1152, 576, 3), np.uint8))
    panels = dict(vis_explain.input_panels(bev, labels.grid_of(label), conf, cls))
    np.testing.assert_array_equal(panels["prediction"], prediction_picture(bev, conf, cls))
    assert (panels["prediction"] == NO_CLASS_COLOUR).all(-1).any()


def test_camera_pair_is_half_size_and_a_small_jpeg(tmp_path):
    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(90, 30, (600, 960, 3)), 0, 255).astype(np.uint8)  # a noisy photograph
    calib = Calibration(fx=500.0, fy=500.0, px=480.0, py=300.0, roll=-90.0, pitch=0.0, yaw=-90.0, x=0.0, y=0.0, z=0.0)
    label = _label()
    conf, cls = _prediction(label)
    pair = render_camera_pair(img, calib, label, conf, cls, z=-1.55)
    assert 600 < pair.shape[0] < 800 and 450 < pair.shape[1] < 560  # two half-size pictures stacked, titled
    path = save_jpeg(tmp_path / "camera.jpg", pair)
    data = path.read_bytes()
    assert data[:3] == b"\xff\xd8\xff"  # JPEG
    assert len(data) < len(png_bytes(pair)) / 2
    with Image.open(io.BytesIO(jpeg_bytes(pair))) as back:
        assert back.size == (pair.shape[1], pair.shape[0])


def test_training_curve_has_loss_and_f1_axes():
    rows = [{"step": s, "loss": 1.0 / s} for s in range(1, 20)] + [{"step": 19, "val": {"conf_f1": 60, "cls_f1": 40}}]
    fig = training_curve(rows)
    ax, ax2 = fig.axes
    assert ax.get_ylabel() == "loss" and ax2.get_ylabel() == "F1 (%)" and "training curve" in ax.get_title()


@pytest.mark.slow  # ~0.7 s: renders the panels
def test_explain_heatmaps_have_colour_bars_and_no_lane_colour(monkeypatch):
    bars = []
    colorbar = Figure.colorbar

    def counted(self, mappable, **kwargs):
        bars.append(mappable)
        return colorbar(self, mappable, **kwargs)

    monkeypatch.setattr(Figure, "colorbar", counted)
    rng = np.random.default_rng(1)
    exp = SimpleNamespace(block_names=["block 1", "block 2"], features=[rng.normal(size=(8, 18, 18)) for _ in range(2)])
    picture = vis_explain.render_features(exp, channels=2)
    assert len(bars) == 4 and all(bar.get_cmap() is HEAT_CMAP for bar in bars)  # one per panel, the heat map
    assert not _near(picture, LANES, 60.0).any()  # jet would give red, yellow, green and blue pixels
    assert _near(picture, np.array([[0.0, 230.0, 255.0]]), 40).any()  # the heat map's cyan


def test_explain_attention_has_a_colour_bar_per_block_and_the_legend(monkeypatch):
    bars, legends = [], []
    colorbar, legend = Figure.colorbar, Figure.legend
    monkeypatch.setattr(Figure, "colorbar", lambda self, m, **kw: bars.append(m) or colorbar(self, m, **kw))
    monkeypatch.setattr(Figure, "legend", lambda self, **kw: legends.append(kw) or legend(self, **kw))
    rng = np.random.default_rng(2)
    exp = SimpleNamespace(
        block_names=["block 1", "block 2"],
        query_maps=[rng.random((18, 18)) for _ in range(2)],
        conf=np.zeros((144, 144)),
        query=(40, 60),
        patch_size=8,
    )
    grid = labels.grid_of(_label())
    picture = vis_explain.render_attention(exp, np.zeros((576, 288, 3), np.uint8), grid)
    assert picture.shape[1] > picture.shape[0] and len(bars) == 2
    names = [h.get_label() for h in legends[0]["handles"]]
    assert names[:6] == [f"lane {i}" for i in range(6)] and "query patch" in names
