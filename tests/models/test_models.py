"""klane.models: every network builds, runs, trains and fuses; the published sizes are exact."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch

from klane.config.model import PillarEncoderConfig
from klane.models import (
    build,
    count_flops,
    count_parameters,
    dummy_batch,
    load_checkpoint,
    model_config,
    names,
    prepare_for_inference,
    save_checkpoint,
)
from klane.models.build import build_encoder
from klane.models.cost import model_cost
from klane.models.lane_net import to_label_orientation
from klane.models.losses import lane_loss, targets_from_label

GRID = 16  # tiny grid (input 128 x 128) so every network runs in a fraction of a second on the CPU


def small_overrides(name: str) -> dict:
    ov: dict = {"grid_size": GRID, "encoder_channels": 8}
    if name.startswith("proj"):
        ov.update(encoder_width=8, proj_blocks=(1, 1, 1))
    if "-gfc-" in name:
        ov.update(hidden_dim=64, mlp_dim=32)
        if "-gfc-t" in name:
            ov.update(heads=2, dim_head=8)
        else:
            ov.update(token_mlp_dim=24)
        if name.endswith("-rowref"):  # F = 64 / 8^2 = 1 channel
            ov.update(head={"hidden": 8, "token_dim": 16, "heads": 2, "dim_head": 8, "mlp_dim": 16})
        else:
            ov.update(c_out=16)
    else:
        ov.update(rnf_widths=(8, 8, 8, 8, 8), head_hidden=16)
    return ov


def fake_label(batch: int, grid: int = GRID) -> torch.Tensor:
    label = torch.full((batch, grid, grid + 6), 255, dtype=torch.uint8)
    label[:, 2:-2, grid // 3] = 2
    label[:, 2:-2, 2 * grid // 3] = 3
    return label


GRID_NAMES = [n for n in names() if not n.endswith("-rowref")]  # grid-seg head; the row head: test_rowref.py


def test_names_cover_the_paper():
    all_names = names()
    assert len(GRID_NAMES) == 60 and len(set(all_names)) == len(all_names) == 60 + 24
    for name in ("proj28-gfc-t3", "pillars-gfc-m5", "proj28-rnf-c13", "proj41-rnf-d23", "proj14-gfc-t1"):
        assert name in all_names


def test_unknown_name_and_override_are_errors():
    with pytest.raises(ValueError, match="proj28-gfc-t3"):
        build("proj29-gfc-t3")
    with pytest.raises(ValueError, match="unknown model override 'hiden_dim'"):
        build("proj28-gfc-t3", hiden_dim=128)
    with pytest.raises(ValueError, match="does not apply"):
        build("proj28-rnf-s8", patch_size=16)
    with pytest.raises(ValueError, match="positive int"):
        build("proj28-gfc-t3", depth=0)
    with pytest.raises(ValueError, match="multiple of patch_size"):
        build("proj28-gfc-t3", hidden_dim=100)


def test_published_size_and_cost():
    """Proj28-GFC-T3: 27,272,520 parameters, 558 GFLOPs a frame (FlopCounterMode, 2 FLOPs per multiply-add)."""
    params, flops = model_cost("proj28-gfc-t3")
    assert params == 27_272_520
    assert round(flops / 1e9) == 558


def test_ablation_overrides_change_the_network():
    cfg = model_config("pillars-gfc-m5", patch_size=16, hidden_dim=2048)
    assert cfg.backbone.patch_size == 16 and cfg.backbone.hidden_dim == 2048 and cfg.backbone.depth == 5
    p16, _ = model_cost("proj28-gfc-t3", patch_size=16)
    p128, _ = model_cost("proj28-gfc-t3", hidden_dim=128)
    assert p16 != 27_272_520 and p128 < 27_272_520


# Exact parameter counts of every network at full size (tests/models/data/parameter_counts.json): a change of any
# network's size shows here, by name. The rows the README's model zoo prints are checked against the README too,
# and proj28-gfc-t3 is the published LLDN-GFC's count (tests/models/test_compat.py).
PARAMETERS = json.loads((Path(__file__).parent / "data" / "parameter_counts.json").read_text())


def test_the_parameter_table_lists_every_network_and_agrees_with_the_readme():
    assert sorted(PARAMETERS) == sorted(names())
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    rows = re.findall(r"\| `([a-z0-9-]+)` \| ([0-9,]+) \|", readme)
    assert len(rows) >= 6
    for name, count in rows:
        assert PARAMETERS[name] == int(count.replace(",", "")), name


@pytest.mark.slow  # ~3.5 s
@pytest.mark.parametrize("name", names())
def test_every_name_builds_at_full_size_with_its_parameter_count(name):
    with torch.device("meta"):
        model = build(name)
    assert count_parameters(model) == PARAMETERS[name]
    assert model.input_kind == ("pillars" if name.startswith("pillars") else "proj")


# Default run: a subset covering every encoder and backbone family; CI's slow run covers all 60 names.
FAST = ("proj28-gfc-t3", "pillars-gfc-m1", "proj41-gfc-t1", "proj14-rnf-s8", "pillars-rnf-d13", "proj28-rnf-c8")
EVERY = [n if n in FAST else pytest.param(n, marks=pytest.mark.slow) for n in GRID_NAMES]


@pytest.mark.parametrize("name", EVERY)
def test_every_name_forward_grad_fuse(name):
    torch.manual_seed(0)
    model = build(name, **small_overrides(name))
    batch = dummy_batch(model, 2)
    out = model(batch)  # train mode: also moves the BN running statistics away from (0, 1)
    assert set(out) == {"conf", "cls_logits"}
    assert out["conf"].shape == (2, GRID, GRID) and out["cls_logits"].shape == (2, 7, GRID, GRID)
    assert torch.isfinite(out["conf"]).all() and torch.isfinite(out["cls_logits"]).all()
    assert float(out["conf"].detach().min()) >= 0 and float(out["conf"].detach().max()) <= 1
    loss, _parts = lane_loss(out, fake_label(2))
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.any())]
    assert not missing, f"no gradient reaches {missing}"

    model.eval()
    with torch.no_grad():
        a, b = model(batch), model(batch)
        fused = model.fuse()(batch)
    assert torch.equal(a["cls_logits"], b["cls_logits"]) and torch.equal(a["conf"], b["conf"])
    assert (fused["cls_logits"] - a["cls_logits"]).abs().max() < 1e-3
    assert (fused["conf"] - a["conf"]).abs().max() < 1e-3


def test_fuse_leaves_the_model_alone_and_is_inference_only():
    model = build("proj28-gfc-t3", **small_overrides("proj28-gfc-t3")).eval()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    fused = model.fuse()
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    assert not any(p.requires_grad for p in fused.parameters())
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    assert fused.input_kind == "proj"


def train_losses(model, loss_fn, label: torch.Tensor, steps: int = 4) -> list[float]:
    """The loss before each of ``steps`` Adam steps (lr 1e-3) on one dummy batch of ``len(label)`` frames."""
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    batch = dummy_batch(model, len(label))
    losses = []
    for _ in range(steps):
        loss, _ = loss_fn(model(batch), label)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses


def test_loss_decreases_on_a_fake_batch():
    torch.manual_seed(0)
    name = "proj28-gfc-t3"
    losses = train_losses(build(name, **small_overrides(name)), lane_loss, fake_label(2))
    assert losses[-1] < losses[0]


def test_loss_targets_and_values():
    label = fake_label(1, 8)
    conf_t, cls_t = targets_from_label(label, 8)
    assert conf_t.shape == (1, 8, 8) and int(conf_t.sum()) == 2 * 4
    assert int(cls_t[0, 0, 0]) == 6 and int(cls_t[0, 2, 8 // 3]) == 2
    logits = torch.full((1, 7, 8, 8), -20.0)
    logits.scatter_(1, cls_t.unsqueeze(1), 20.0)
    _, parts = lane_loss({"conf": conf_t.clone(), "cls_logits": logits}, label)
    assert float(parts["dice"]) < 1e-5 and float(parts["ce"]) < 1e-5
    _total, parts = lane_loss({"conf": 1 - conf_t, "cls_logits": -logits}, label)
    assert float(parts["dice"]) > 0.99 and float(parts["ce"]) > 10
    bad = label.clone()
    bad[0, 0, 0] = 9
    with pytest.raises(ValueError, match="outside"):
        lane_loss({"conf": conf_t, "cls_logits": logits}, bad)


def test_outputs_are_flipped_to_label_orientation():
    conf_logit = torch.full((1, 1, 4, 4), -10.0)
    conf_logit[0, 0, 0, 1] = 10.0  # projection row 0 (nearest), col 1 (second from the right)
    cls = torch.arange(7 * 16, dtype=torch.float32).reshape(1, 7, 4, 4)
    out = to_label_orientation(conf_logit, cls)
    assert out["conf"][0, 3, 2] > 0.99 and out["conf"].sum() < 1.01
    assert out["cls_logits"][0, 0, 3, 3] == cls[0, 0, 0, 0]


def test_pillar_scatter_cells_clip_and_empty_rows():
    enc, _ = build_encoder(PillarEncoderConfig(), grid_size=144)
    enc.eval()
    pillars = torch.zeros(1, 4, 32, 7)
    pillars[0, 0, :3] = torch.rand(3, 7) + 0.1
    pillars[0, 1, :2] = torch.rand(2, 7) + 0.1
    indices = torch.tensor([[[0, 5, 7], [0, 144, 144], [0, 0, 0], [0, 0, 0]]], dtype=torch.int32)  # 2 empty rows
    with torch.no_grad():
        canvas = enc(pillars, indices)
    assert canvas.shape == (1, 64, 144, 144)
    filled = canvas.abs().sum(1)[0] > 0
    assert filled[5, 7] and filled[143, 143]
    assert int(filled.sum()) <= 2 and not filled[0, 0]


def test_pillar_model_full_size_input_shape_check():
    model = build("pillars-gfc-t1", **small_overrides("pillars-gfc-t1"))
    with pytest.raises(KeyError, match="pillar_indices"):
        model({"pillars": torch.zeros(1, 10, 32, 7)})
    with pytest.raises(ValueError, match="expected"):
        build("proj28-gfc-t3", **small_overrides("proj28-gfc-t3"))({"proj": torch.zeros(1, 3, 100, 100)})


def test_prepare_for_inference_is_a_noop_on_cpu():
    model = build("pillars-gfc-t1", **small_overrides("pillars-gfc-t1"))
    prepared = prepare_for_inference(model, "cpu")
    assert prepared is model and not model.training


def test_checkpoint_round_trip_and_overwrite(tmp_path):
    name = "proj28-gfc-t3"
    model = build(name, **small_overrides(name)).eval()
    path = tmp_path / "run" / "best.pt"
    save_checkpoint(path, model, {"train": {"lr": 2e-4}}, epoch=3, optimizer={"step": 1})
    with pytest.raises(FileExistsError):
        save_checkpoint(path, model, {}, epoch=4)
    loaded, ckpt = load_checkpoint(path)
    assert ckpt["epoch"] == 3 and ckpt["config"]["model"]["name"] == name and ckpt["optimizer"] == {"step": 1}
    assert ckpt["config"]["train"] == {"lr": 2e-4}
    assert all(p.requires_grad for p in loaded.parameters())  # trainable again after loading (resume)
    batch = dummy_batch(model, 1)
    with torch.no_grad():
        assert torch.equal(model(batch)["cls_logits"], loaded.eval()(batch)["cls_logits"])
    save_checkpoint(path, model, {}, epoch=5, overwrite=True)
    assert load_checkpoint(str(path))[1]["epoch"] == 5
    assert [p.name for p in path.parent.iterdir()] == ["best.pt"]  # no temp files left behind
    torch.save({"net": {}}, tmp_path / "other.pth")
    with pytest.raises(ValueError, match="not a klane checkpoint"):
        load_checkpoint(tmp_path / "other.pth")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


def test_count_flops_on_a_real_small_model_matches_meta():
    name = "pillars-gfc-t1"
    model = build(name, **small_overrides(name)).eval()
    real = count_flops(model)
    _, meta = model_cost(name, **small_overrides(name))
    assert real == meta > 0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["proj28-gfc-t3", "pillars-gfc-m5", "proj28-rnf-c13"])
def test_full_size_forward(name):
    model = build(name).eval()
    with torch.no_grad():
        out = model(dummy_batch(model, 1))
        fused = model.fuse()(dummy_batch(model, 1))
    assert out["conf"].shape == (1, 144, 144) and out["cls_logits"].shape == (1, 7, 144, 144)
    assert torch.isfinite(out["cls_logits"]).all()
    assert (fused["cls_logits"] - out["cls_logits"]).abs().max() < 1e-3


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("name", ["proj28-gfc-t3", "pillars-gfc-m1"])
def test_cuda_bf16_channels_last_close_to_fp32(name):
    model = build(name, **small_overrides(name)).eval()
    batch = dummy_batch(model, 2)
    with torch.no_grad():
        ref = model(batch)
        prepared = prepare_for_inference(model.fuse(), "cuda")
        out = prepared({k: v.cuda() for k, v in batch.items()})
    assert out["conf"].device.type == "cuda" and out["conf"].dtype == torch.float32
    assert (out["conf"].cpu() - ref["conf"]).abs().max() < 0.05


@pytest.mark.parametrize(
    "ablation", [{"patch_size": 16, "hidden_dim": 256}, {"hidden_dim": 128}, {"hidden_dim": 512, "patch_size": 16}]
)
def test_ablation_variants_run_and_fuse(ablation):
    ov = {**small_overrides("pillars-gfc-t1"), "grid_size": 32, **ablation}
    model = build("pillars-gfc-t1", **ov)
    batch = dummy_batch(model, 1)
    model(batch)
    model.eval()
    with torch.no_grad():
        a, f = model(batch), model.fuse()(batch)
    assert a["cls_logits"].shape == (1, 7, 32, 32)
    assert model.backbone.tokens_to_map(torch.zeros(1, model.backbone.num_tokens, ov["hidden_dim"])).shape == (
        1,
        ov["hidden_dim"] // ov.get("patch_size", 8) ** 2,
        32,
        32,
    )
    assert (a["cls_logits"] - f["cls_logits"]).abs().max() < 1e-3


@pytest.mark.parametrize("name", ["proj28-gfc-t3", "pillars-rnf-s8"])
def test_fuse_keeps_the_device_and_cuts_flops(name):
    """Fusing builds every new tensor on the model's device (meta here stands in for CUDA)."""
    with torch.device("meta"):
        model = build(name)
    fused = model.eval().fuse()
    assert {p.device.type for p in fused.parameters()} == {"meta"}
    batch = dummy_batch(model, 1, "meta")
    assert count_flops(fused, batch) < 0.9 * count_flops(model, batch)


def test_module_sizes_come_from_the_configs_only():
    """The built modules take every size as a keyword without a default: the defaults live in klane.config.model's
    dataclasses alone, and models.build cannot pass a size to the wrong parameter of a reordered constructor."""
    import inspect

    from klane.models.backbones.gfc import GFCMixer, GFCTransformer
    from klane.models.backbones.rnf import RNF
    from klane.models.encoders.pillars import PillarEncoder
    from klane.models.encoders.projector import ProjectorEncoder
    from klane.models.heads.grid_seg import GridSegHead
    from klane.models.heads.row_ref import RowRefHead
    from klane.models.layers.resnet import ResNetTrunk

    for cls in (ProjectorEncoder, PillarEncoder, ResNetTrunk, GFCTransformer, GFCMixer, RNF, GridSegHead, RowRefHead):
        params = list(inspect.signature(cls.__init__).parameters.values())[1:]
        loose = [p.name for p in params if p.kind is not p.KEYWORD_ONLY or p.default is not p.empty]
        assert loose == [], f"{cls.__name__}: {loose} positional or defaulted"
