"""The row-wise lane correlation head (RowRef): batched head == the published per-row loop (independent reference in
reference_rowref.py) on random weights, faithful and not; outputs, gradients, determinism, fusing, the loss."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from klane.compat import load_official, to_official
from klane.config import HeadConfig, RowRefHeadConfig, apply_overrides, load_preset, model_config_from_dict
from klane.models import build, dummy_batch, load_checkpoint, model_config, names, save_checkpoint
from klane.models.build import build_head
from klane.models.heads.row_ref import RowRefHead, write_rows
from klane.models.losses import lane_loss, loss_for, row_loss, row_targets
from klane.models.row_net import ROW_KEYS, stage_outputs, stage_to_label_orientation
from tests.models.reference import random_official_state
from tests.models.reference_rowref import reference_row_head, reference_row_loss

G = 32  # grid side of the head tests (input 256 x 256); F = 128 / 4^2 = 8 channels as published
SMALL = {
    "grid_size": G,
    "encoder": {"width": 8, "layers": (1, 1, 1), "out_channels": 8},
    "backbone": {"patch_size": 4, "hidden_dim": 128, "depth": 1, "heads": 2, "dim_head": 16, "mlp_dim": 32},
    "head": {"hidden": 24, "token_dim": 32, "heads": 4, "dim_head": 8, "mlp_dim": 48},
}
NAME = "proj28-gfc-t3-rowref"


def small(**head) -> dict:
    """The SMALL fields with ``head`` fields set on top (e.g. ``faithful=False``)."""
    return {**SMALL, "head": {**SMALL["head"], **head}}


def shaped_official_state(seed: int = 0, **head) -> dict:
    """Random published-layout weights of the SMALL network, nudged so that one forward exercises every path:
    lane 4 never exists, lanes 0..3 do (lane 5 is left to chance), lane 2 copies lane 1's column branch (their
    strips overlap completely: the later lane wins the write-back), lane 3 prefers column 0 and lane 0 column G-1
    (strips reach into the zero padding), and stage 2 of lane 2 copies lane 1 (two lanes pick one cell)."""
    model = build(NAME, **small(**head))
    names_shapes = [
        (k, tuple(v.shape), "int64" if v.dtype == torch.int64 else "float32") for k, v in to_official(model).items()
    ]
    sd = random_official_state(names_shapes, seed=seed)
    for i, bias in ((0, 1.5), (1, 1.5), (2, 1.5), (3, 1.5), (4, -6.0)):
        sd[f"heads.ext_{i}.2.bias"] = torch.tensor([bias, -bias])
    for stage in ("cls", "cls2"):
        for part in (
            "0.weight",
            "0.bias",
            "1.weight",
            "1.bias",
            "1.running_mean",
            "1.running_var",
            "2.weight",
            "2.bias",
        ):
            sd[f"heads.{stage}_2.{part}"] = sd[f"heads.{stage}_1.{part}"].clone()
    sd["heads.cls_3.2.bias"][0] += 4.0
    sd["heads.cls_0.2.bias"][-1] += 4.0
    sd["heads.ext2_1.2.bias"] = torch.tensor([2.0, -2.0])
    sd["heads.ext2_2.2.bias"] = torch.tensor([2.0, -2.0])
    return sd


@pytest.fixture(scope="module")
def official_sd():
    return shaped_official_state(seed=4)


def _fmap(batch: int = 3, seed: int = 0) -> torch.Tensor:
    return torch.randn(batch, 8, G, G, generator=torch.Generator().manual_seed(seed))


def _compare_to_reference(head: RowRefHead, sd: dict, fmap: torch.Tensor, faithful: bool) -> dict:
    with torch.no_grad():
        raw = head(fmap)
        ref = reference_row_head(sd, fmap, head.lane_embeddings, faithful, heads=SMALL["head"]["heads"])
    k = head.num_lanes
    assert [torch.nonzero(e).flatten().tolist() for e in raw["exists"]] == ref["exists"]
    torch.testing.assert_close(raw["refined"], ref["refined"], rtol=1e-4, atol=1e-5)
    for stage, (ext, cls) in {"1": ("ext", "cls"), "2": ("ext2", "cls2")}.items():
        ext_ref = torch.stack([ref[f"{ext}_{i}"] for i in range(k)], 1)  # (B, K, G, 2)
        cls_ref = torch.stack([ref[f"{cls}_{i}"] for i in range(k)], 1)  # (B, K, G, G)
        torch.testing.assert_close(raw["ext" + stage].softmax(-1), ext_ref, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(raw["cls" + stage].softmax(-1), cls_ref, rtol=1e-4, atol=1e-6)
    for stage, decoded in (("2", "decoded"), ("1", "decoded_1")):
        ours = stage_to_label_orientation(raw, int(stage))
        conf_np, cls_np = ref[decoded]
        conf_ref = torch.tensor(conf_np, dtype=torch.float32).flip(-2, -1)  # label orientation
        cls_ref = torch.tensor(cls_np, dtype=torch.float32).flip(-2, -1)  # (B, 7, G, G) published map
        assert torch.equal(ours["conf"], conf_ref), stage
        assert torch.equal(ours["cls_logits"][:, :k], cls_ref[:, :k]), stage  # the published lane channels
        lane_cells = conf_ref.bool()
        ids = ours["cls_logits"].argmax(1)
        ref_ids = torch.from_numpy(np.argmax(cls_np, axis=1)).flip(-2, -1)  # np.argmax: first max, the lower id
        assert torch.equal(ids[lane_cells], ref_ids[lane_cells]), stage
        assert (ids[~lane_cells] == k).all() and (ref_ids[~lane_cells] == 0).all()  # the published decode quirk
    return ref


@pytest.mark.parametrize("faithful", [True, False])
def test_head_matches_the_published_per_row_loop(official_sd, faithful):
    model = load_official(official_sd, NAME, **small(faithful=faithful)).eval()
    assert model.head.faithful is faithful
    fmap = _fmap()
    ref = _compare_to_reference(model.head, official_sd, fmap, faithful)
    # the fixture did exercise what it claims: absent and existing lanes, overlapping strips, two lanes in one cell
    assert all(4 not in lanes and {0, 1, 2, 3} <= set(lanes) for lanes in ref["exists"])
    assert (ref["decoded"][1][:, :6].sum(1) >= 2).any()


def test_faithful_flag_changes_only_the_written_rows(official_sd):
    fmap = _fmap()
    heads = [load_official(official_sd, NAME, **small(faithful=f)).eval().head for f in (True, False)]
    with torch.no_grad():
        faithful, fixed = (h(fmap)["refined"] for h in heads)
    differs = (faithful != fixed).any(1)  # (B, G, G)
    assert differs.any()  # the flag matters...
    rows = differs.any(-1).nonzero()[:, 1]
    assert (rows >= G - 6).all()  # ... only in the rows the k-th lane (k <= 5) skips: G-1-k .. G-1


def test_write_rows_is_the_stale_loop_bound():
    exists = torch.tensor([[True, False, True, True, False, True]])
    rows = write_rows(exists, 10, faithful=True)[0]
    assert rows.sum(-1).tolist() == [9, 0, 8, 7, 0, 6]  # k-th existing lane: rows 0 .. G-2-k
    assert not rows[:, -1].any()
    assert write_rows(exists, 10, faithful=False)[0].sum(-1).tolist() == [10, 0, 10, 10, 0, 10]
    assert write_rows(torch.ones(1, 6, dtype=torch.bool), 4, True)[0].sum(-1).tolist() == [3, 2, 1, 0, 0, 0]


def test_no_existing_lane_leaves_the_map_alone(official_sd):
    sd = dict(official_sd)
    for i in range(6):
        sd[f"heads.ext_{i}.2.bias"] = torch.tensor([-8.0, 8.0])
    model = load_official(sd, NAME, **SMALL).eval()
    fmap = _fmap(2, seed=1)
    ref = _compare_to_reference(model.head, sd, fmap, True)
    assert ref["exists"] == [[], []]
    with torch.no_grad():
        assert torch.equal(model.head(fmap)["refined"], fmap)


def test_fused_head_gives_the_same_outputs(official_sd):
    model = load_official(official_sd, NAME, **SMALL).eval()
    batch = dummy_batch(model, 2)
    fused = model.fuse()
    with torch.no_grad():
        a, b = model(batch), fused(batch)
    assert not any(p.requires_grad for p in fused.parameters()) and not fused.training
    assert all(
        torch.equal(v, model.state_dict()[k]) for k, v in load_official(official_sd, NAME, **SMALL).state_dict().items()
    )  # fusing leaves the model alone
    for key in ("conf", "cls_logits", "stage1_conf", "stage1_cls_logits"):
        assert torch.equal(a[key], b[key]), key
    for key in ("row_ext", "row_cls", "stage1_row_ext", "stage1_row_cls"):
        torch.testing.assert_close(a[key], b[key], rtol=1e-4, atol=1e-6)


def test_outputs_contract_and_label_orientation(official_sd):
    model = load_official(official_sd, NAME, **SMALL).eval()
    batch = dummy_batch(model, 2)
    with torch.no_grad():
        out = model(batch)
        raw = model.head(model.backbone(model.encode(batch)))
    assert set(out) == set(ROW_KEYS) | {"stage1_" + k for k in ROW_KEYS}
    assert all(isinstance(v, torch.Tensor) for v in out.values())
    shapes = {
        "conf": (2, G, G),
        "cls_logits": (2, 7, G, G),
        "row_ext": (2, 6, G),
        "row_cls": (2, 6, G, G),
        "row_ext_logits": (2, 6, G, 2),
        "row_cls_logits": (2, 6, G, G),
    }
    for key, shape in shapes.items():
        assert tuple(out[key].shape) == shape and tuple(out["stage1_" + key].shape) == shape, key
    assert set(out["conf"].unique().tolist()) <= {0.0, 1.0}
    # label orientation: label row r is projection row G-1-r, label column c projection column G-1-c
    torch.testing.assert_close(out["row_ext"][:, :, 0], raw["ext2"].softmax(-1)[:, :, G - 1, 0])
    torch.testing.assert_close(out["row_cls"][:, 2, 1, 0], raw["cls2"].softmax(-1)[:, 2, G - 2, G - 1])
    # conf is where some lane row picked the cell; argmax of cls_logits there is the lowest such lane id
    in_row = out["row_ext"] >= 0.5
    col = out["row_cls"].argmax(-1)
    b, i, r = in_row.nonzero(as_tuple=True)
    assert (out["conf"][b, r, col[b, i, r]] == 1).all() and int(out["conf"].sum()) <= len(b)
    assert stage_outputs(out, 1)["row_ext"] is out["stage1_row_ext"]
    with pytest.raises(ValueError, match="stage"):
        stage_outputs(out, 3)


def test_map_size_is_checked():
    cfg = RowRefHeadConfig(hidden=8, token_dim=16, heads=2, dim_head=8, mlp_dim=16)
    head = build_head(cfg, in_channels=2, grid_size=16)
    with pytest.raises(ValueError, match="16 x 16"):
        head(torch.zeros(1, 2, 20, 20))


def test_names_and_typed_config():
    row_names = [n for n in names() if n.endswith("-rowref")]
    assert len(row_names) == 4 * 6 and "proj28-gfc-t3-rowref" in row_names and "pillars-gfc-m5-rowref" in row_names
    assert not any("rnf" in n for n in row_names)
    cfg = model_config(NAME)
    assert isinstance(cfg.head, RowRefHeadConfig) and isinstance(model_config("proj28-gfc-t3").head, HeadConfig)
    assert cfg.backbone.out_conv is False and cfg.head.faithful is True and cfg.head.threshold == 0.3
    assert model_config(NAME, head={"faithful": False, "threshold": 0.5}).head.threshold == 0.5
    assert model_config("PROJ28-GFC-T3-ROWREF") == cfg
    with pytest.raises(ValueError, match="unknown model"):
        build("proj28-rnf-s8-rowref")
    with pytest.raises(KeyError, match="unknown key 'hidden_dim'.*faithful"):  # the valid keys are listed
        model_config(NAME, head={"hidden_dim": 16})
    with pytest.raises(KeyError, match="unknown key 'faithful'"):
        model_config("proj28-gfc-t3", head={"faithful": False})
    with pytest.raises(TypeError, match="faithful.*expected bool"):
        model_config(NAME, head={"faithful": 1})
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        model_config(NAME, head={"threshold": 2})
    with pytest.raises(ValueError, match="off_grid"):
        model_config(NAME, head={"off_grid": -1})
    with pytest.raises(ValueError, match="out_conv must be False"):
        model_config(NAME, backbone={"out_conv": True})
    with pytest.raises(ValueError, match="head is a HeadConfig, expected a RowRefHeadConfig"):
        model_config(NAME, head=HeadConfig())
    # --set model.name=...-rowref starts from that network's defaults, the head included
    assert apply_overrides(load_preset("proj28-gfc-t3"), ["model.name=proj28-gfc-t3-rowref"]).model == cfg
    fixed = apply_overrides(load_preset("proj28-gfc-t3-rowref"), ["model.head.faithful=False"]).model
    assert fixed.head.faithful is False and model_config_from_dict(dataclasses.asdict(fixed)) == fixed


def fake_row_label(batch: int, grid: int = G) -> torch.Tensor:
    """Lanes 0..4 straight along label columns 2, 2 + s, ... (s = grid // 6: 5 for G = 32); lane 3 two cells wide in
    rows 5-6 (rows the published loss ignores); lane 5 only in the first 4 rows, at column 2 + 5 s."""
    step = grid // 6
    label = torch.full((batch, grid, grid + 6), 255, dtype=torch.uint8)
    for lane in range(5):
        label[:, 1:-1, 2 + step * lane] = lane
    label[:, 5:7, 2 + step * 3 + 1] = 3
    label[:, :4, 2 + step * 5] = 5
    return label


def test_row_targets_follow_the_published_one_hot():
    lane_row, empty_row, column = row_targets(fake_row_label(1), G)
    assert lane_row[0, 1].sum() == G - 2 and empty_row[0, 1, [0, G - 1]].all() and column[0, 1, 10] == 7
    assert lane_row[0, 3].sum() == G - 4 and not lane_row[0, 3, 5:7].any() and not empty_row[0, 3, 5:7].any()
    assert lane_row[0, 5, :4].all() and empty_row[0, 5, 4:].all()


def test_row_loss_equals_the_published_formula(official_sd):
    model = load_official(official_sd, NAME, **SMALL).eval()
    label = fake_row_label(2)
    with torch.no_grad():
        out = model(dummy_batch(model, 2))
    probs = {}
    for prefix, (ext, cls) in {"stage1_": ("ext", "cls"), "": ("ext2", "cls2")}.items():
        for i in range(6):  # published-style probabilities: projection orientation
            probs[f"{ext}_{i}"] = out[prefix + "row_ext_logits"][:, i].flip(1).softmax(-1)
            probs[f"{cls}_{i}"] = out[prefix + "row_cls_logits"][:, i].flip(1, 2).softmax(-1)
    total, parts = row_loss(out, label)
    expected = reference_row_loss(probs, label[..., :G].numpy())
    assert abs(float(total) - expected) < 1e-4 * max(1.0, expected)
    assert set(parts) == {"ext", "cls", "ext2", "cls2"}
    empty = torch.full_like(label, 255)
    total, parts = row_loss(out, empty)  # no lane rows: the column terms are 0, not 0/0
    assert torch.isfinite(total) and float(parts["cls"]) == 0.0


def test_loss_for_dispatches_by_head():
    with torch.device("meta"):
        grid, row = build("proj28-gfc-t3"), build(NAME)
    assert loss_for(grid) is lane_loss and loss_for(row) is row_loss
    assert loss_for(NAME) is row_loss and loss_for("pillars-gfc-m5") is lane_loss
    wrapped = torch.nn.Module()
    wrapped.module = row
    assert loss_for(wrapped) is row_loss


def test_gradients_reach_every_parameter_and_loss_decreases(official_sd):
    model = load_official(official_sd, NAME, **SMALL)
    for p in model.parameters():
        p.requires_grad_(True)
    model.train()
    batch, label = dummy_batch(model, 2), fake_row_label(2)
    loss, _ = row_loss(model(batch), label)
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.any()]
    assert not missing, f"no gradient reaches {missing}"
    assert "head.lane_embeddings" not in dict(model.named_parameters())  # a fixed buffer, as published

    from tests.models.test_models import train_losses

    torch.manual_seed(0)
    losses = train_losses(build(NAME, **small(faithful=False)), row_loss, label)
    assert losses[-1] < losses[0]


def test_eval_is_deterministic_and_checkpoints_round_trip(official_sd, tmp_path):
    model = load_official(official_sd, NAME, **small(faithful=False)).eval()
    batch = dummy_batch(model, 2)
    with torch.no_grad():
        a, b = model(batch), model(batch)
    assert all(torch.equal(a[k], b[k]) for k in a)
    save_checkpoint(tmp_path / "rowref.pt", model, {}, epoch=1)
    loaded, ckpt = load_checkpoint(tmp_path / "rowref.pt")
    assert ckpt["config"]["model"]["head"]["faithful"] is False and loaded.head.faithful is False
    assert torch.equal(loaded.head.lane_embeddings, model.head.lane_embeddings)
    with torch.no_grad():
        c = loaded.eval()(batch)
    assert all(torch.equal(a[k], c[k]) for k in a)


@pytest.mark.slow  # ~0.7 s
def test_meta_build_and_cost():
    """klane models counts the head: its FLOPs (all six lane tokens, as ours always computes them) on top of the
    encoder + GFC-T3 map, which the grid-seg network shares up to its 1x1 conv."""
    from torch.utils.flop_counter import FlopCounterMode

    from klane.models.cost import cost_table, model_cost

    params, flops = model_cost(NAME)
    assert params == 58_342_040  # see test_official_rowref.test_published_parameter_count
    with torch.device("meta"):
        head = build(NAME).head.eval()
        counter = FlopCounterMode(display=False)
        with torch.no_grad(), counter:
            head(torch.empty(1, 8, 144, 144))
    k, fg, s, g, t, strip = 6, 8 * 144, 512, 144, 1024, 5 * 8 * 144
    branches = 2 * k * 2 * g * (fg * s + s * 2 + fg * s + s * g)  # two stages of ext + cls, 2 FLOPs per MAC
    linears = 2 * k * (strip * t + t * 3 * t + t * t + 2 * t * 2048 + t * strip)  # token, qkv, proj, FF, out
    assert abs(counter.get_total_flops() - (branches + linears)) < 0.001 * (branches + linears)
    assert round((branches + linears) / 1e9, 1) == 4.6
    assert cost_table([NAME])[NAME] == (params, flops)


ROW_FAST = ("proj28-gfc-t3-rowref", "pillars-gfc-m1-rowref")
ROW_EVERY = [n if n in ROW_FAST else pytest.param(n, marks=pytest.mark.slow) for n in names() if n.endswith("-rowref")]


@pytest.mark.parametrize("name", ROW_EVERY)
def test_every_rowref_name_forward_grad_fuse(name):
    from tests.models.test_models import GRID, small_overrides

    torch.manual_seed(0)
    model = build(name, **small_overrides(name))
    batch = dummy_batch(model, 2)
    out = model(batch)
    assert out["conf"].shape == (2, GRID, GRID) and out["cls_logits"].shape == (2, 7, GRID, GRID)
    assert all(torch.isfinite(v).all() for v in out.values())
    loss, _ = loss_for(model)(out, fake_row_label(2, GRID))
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.any()]
    assert not missing, f"no gradient reaches {missing}"
    model.eval()
    with torch.no_grad():
        a, b, fused = model(batch), model(batch), model.fuse()(batch)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert torch.equal(a["conf"], fused["conf"]) and torch.equal(a["cls_logits"], fused["cls_logits"])


@pytest.mark.slow  # ~0.8 s
@pytest.mark.parametrize("preset", ["proj28-gfc-t3-rowref", "demo-rowref"])
def test_presets(preset):
    from klane.models.cost import model_cost

    cfg = load_preset(preset)
    params, _ = model_cost(cfg.model)
    if preset == "demo-rowref":  # CPU-sized, trained from scratch with the fixed write-back, on the demo's trunk
        demo = load_preset("demo").model
        assert params < 3_000_000 and cfg.model.head.faithful is False
        assert cfg.model.encoder == demo.encoder and cfg.model.backbone == dataclasses.replace(
            demo.backbone, out_conv=False
        )
    else:  # the published run: Adam 1e-4, batch 4, 35 epochs, seed 2021, published write-back
        assert params == 58_342_040 and cfg.model == model_config(NAME) and cfg.model.head.faithful is True
        assert (cfg.train.lr, cfg.train.batch_size, cfg.train.epochs, cfg.train.seed) == (1e-4, 4, 35, 2021)
