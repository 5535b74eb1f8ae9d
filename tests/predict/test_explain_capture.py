"""Explain: hooks leave outputs unchanged (klane.explain.capture), attention rows sum to one, query mapping, the
default query (klane.explain.frame), pictures (klane.explain.pictures)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from klane.explain import capture as explain
from klane.explain import frame as engine_explain
from klane.explain import pictures as vis_explain
from klane.io.prediction import class_ids
from klane.models import build, dummy_batch

TINY = {"encoder_channels": 4, "hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32, "c_out": 8, "head_hidden": 8}
TINY_RNF = {"encoder_channels": 4, "rnf_widths": (4, 4, 8, 8, 8), "head_hidden": 8}


def _tiny(name: str, **extra):
    torch.manual_seed(0)
    overrides = (
        TINY_RNF
        if "rnf" in name
        else {k: v for k, v in TINY.items() if "gfc-t" in name or k not in ("heads", "dim_head")}
    )
    return build(name, **overrides, **extra).eval()


@pytest.fixture(scope="module")
def gfct():
    return _tiny("pillars-gfc-t3")


@pytest.fixture(scope="module")
def batch(gfct):
    return dummy_batch(gfct, seed=1)


@pytest.mark.parametrize("name", ["pillars-gfc-t3", "pillars-gfc-m1", "pillars-rnf-s13"])
def test_capture_leaves_outputs_unchanged(name):
    model = _tiny(name)
    batch = dummy_batch(model, seed=2)
    with torch.no_grad():
        before = model(batch)
    exp = explain.capture(model, batch, query=(70, 70))
    with torch.no_grad():
        after = model(batch)
    assert np.array_equal(exp.conf, before["conf"][0].numpy())
    assert np.array_equal(exp.cls_logits, before["cls_logits"][0].numpy())
    assert torch.equal(after["conf"], before["conf"]) and torch.equal(after["cls_logits"], before["cls_logits"])
    # All hooks removed again.
    assert not any(m._forward_hooks for m in model.modules())


def test_gfc_features_are_what_the_network_uses(gfct, batch):
    exp = explain.capture(gfct, batch)
    bb = gfct.backbone
    assert exp.block_names == ["block 1", "block 2", "block 3"]
    assert [f.shape for f in exp.features] == [(1, 144, 144)] * 3  # N_h / p^2 = 64 / 64
    # The last block's map, flipped back to projection orientation, through the network's own tail and head.
    last = torch.from_numpy(exp.features[-1].copy()).flip(-2, -1)[None]
    with torch.no_grad():
        raw = gfct.head(bb.out_conv(last))
        ref = gfct(batch)
    conf = torch.sigmoid(raw["conf_logit"][0, 0].flip(-2, -1))
    assert torch.allclose(conf, ref["conf"][0], atol=1e-6)


def test_attention_rows_sum_to_one(gfct, batch):
    exp = explain.capture(gfct, batch, query=(10, 100))
    assert len(exp.attention) == 3
    for a in exp.attention:
        assert a.shape == (2, 324, 324)
        assert np.allclose(a.sum(-1), 1.0, atol=1e-5)
        assert (a >= 0).all()
    assert len(exp.query_maps) == 3
    for m in exp.query_maps:
        assert m.shape == (144, 144)
        assert np.isclose(m.sum() / 64.0, 1.0, atol=1e-5)  # each patch value spread on 8 x 8 cells
    token = exp.query_token
    ref = explain.attention_to_map(exp.attention[1][:, token].mean(0), 144, 8)
    assert np.array_equal(exp.query_maps[1], ref)


def test_mixer_and_rnf_have_no_attention():
    exp = explain.capture(_tiny("pillars-gfc-m1"), dummy_batch(_tiny("pillars-gfc-m1")), query=(5, 5))
    assert exp.attention == [] and exp.query_maps == []
    model = _tiny("pillars-rnf-s13")
    exp = explain.capture(model, dummy_batch(model))
    assert exp.block_names == [f"stage {i}" for i in range(1, 6)]
    assert [f.shape for f in exp.features] == [(c, 144, 144) for c in (4, 4, 8, 8, 8)]


def test_query_token_follows_the_flip():
    # Label cell (0, 0) is the far-left corner = the last patch of the projection-orientation token order.
    assert explain.query_token((0, 0), 144, 8) == 323
    assert explain.query_token((143, 143), 144, 8) == 0
    assert explain.query_token((143, 0), 144, 8) == 17  # nearest row, leftmost = first row of patches, last col
    with pytest.raises(ValueError, match="outside"):
        explain.query_token((144, 0), 144, 8)
    row = np.zeros(324)
    row[explain.query_token((20, 30), 144, 8)] = 1.0
    amap = explain.attention_to_map(row, 144, 8)
    r, c = np.nonzero(amap)
    assert (r.min(), r.max(), c.min(), c.max()) == (16, 23, 24, 31)


def test_default_query_finds_the_occluded_lane():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "heuristic"))
    from heuristic_clouds import line_polylines, paint, ring_ground

    from klane.geometry import labels

    grid = labels.grid_of(labels.rasterize_polylines(line_polylines()))
    cloud = paint(ring_ground(np.random.default_rng(0)))
    # Sparse far rings alone are no occlusion: the query goes to the ego lane's centre.
    row, col = engine_explain.default_query(grid, {"x": cloud[:, 0], "y": cloud[:, 1], "z": cloud[:, 2]})
    assert row == 72 and abs(labels.cell_center_xy(row, col)[1]) < 0.2
    # A car ahead-right at 15 m (points on its rear face) shadows the y = -1.75 line behind it.
    az = np.arctan2(cloud[:, 1], cloud[:, 0])
    car_az = (np.arctan2(-2.8, 15.0), np.arctan2(-0.8, 15.0))
    shadow = (az > car_az[0]) & (az < car_az[1]) & (np.hypot(cloud[:, 0], cloud[:, 1]) > 15.0)
    yy, zz = np.meshgrid(np.linspace(-2.8, -0.8, 40), np.linspace(-1.0, 0.0, 10))
    car = np.stack([np.full(yy.size, 15.0), yy.ravel(), zz.ravel()], axis=1)
    pts = np.concatenate([cloud[~shadow, :3], car])
    row, col = engine_explain.default_query(grid, {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]})
    assert grid[row, col] in (3, 4)  # the shadow wedge also reaches the y = -5.25 line far ahead
    assert labels.cell_center_xy(row, col)[0] > 15.0
    occluded = engine_explain.occluded_cells(grid, {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]})
    assert 3 in grid[occluded] and set(np.unique(grid[occluded])) <= {3, 4}
    x_occ = labels.cell_center_xy(*np.nonzero(occluded))[0]
    assert x_occ.min() > 15.0


@pytest.mark.slow  # ~0.7 s
def test_pictures_have_the_right_sizes(gfct, batch):
    exp = explain.capture(gfct, batch, query=(40, 60))
    bev = np.zeros((576, 288, 3), np.uint8)
    grid = np.full((144, 144), 255, np.uint8)
    grid[:, 60] = 2
    inp = vis_explain.render_input(bev, grid, exp.conf, class_ids(exp.cls_logits))
    feats = vis_explain.render_features(exp)
    att = vis_explain.render_attention(exp, bev, grid)
    for img in (inp, feats, att):
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        assert img.shape[0] > 100 and img.shape[1] > 100
    assert att.shape[1] > att.shape[0]  # three tall (2:1) panels side by side
    lanes = vis_explain.overlay_grid(bev, grid)
    assert lanes.shape == bev.shape and (lanes[:, 120:122] == (255, 255, 0)).all()
    boxed = vis_explain._draw_box(bev, (40, 60), 8, 144)
    r, c = np.nonzero(boxed[..., 0])
    assert (r.min(), r.max(), c.min(), c.max()) == (40 * 4, 48 * 4 - 1, 56 * 2, 64 * 2 - 1)
