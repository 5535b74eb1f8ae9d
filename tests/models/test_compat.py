"""klane.compat: the published Proj28-GFC-T3 layout loads strictly and gives the published forward's outputs."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from klane.compat import load_official, official_to_ours, to_official
from klane.models import build, count_parameters
from tests.models.reference import random_official_state, read_key_list, reference_forward

KEYS = read_key_list(Path(__file__).parent / "data" / "official-proj28-gfc-t3-seg.keys.txt")
SMALL = {
    "encoder_width": 8,
    "proj_blocks": (2, 2, 2),
    "encoder_channels": 16,
    "hidden_dim": 128,
    "depth": 2,
    "heads": 4,
    "mlp_dim": 64,
    "c_out": 32,
    "grid_size": 48,
}


@pytest.fixture(scope="module")
def official_sd():
    return random_official_state(KEYS, seed=1)


def test_key_list_is_the_published_layout():
    assert len(KEYS) == 223
    params = sum(
        math.prod(s) for k, s, _ in KEYS if not k.startswith("conv1.") and "running" not in k and "num_batches" not in k
    )
    assert params == count_parameters(build("proj28-gfc-t3")) == 27_272_520


@pytest.mark.slow  # ~0.7 s
@pytest.mark.parametrize("wrap", ["bare", "net", "module", "net+module"])
def test_load_official_maps_every_key(official_sd, wrap):
    sd = {("module." + k if "module" in wrap else k): v for k, v in official_sd.items()}
    src = {"net": sd, "epoch": 3} if "net" in wrap else sd
    model = load_official(src)
    ours = model.state_dict()
    for key, value in official_sd.items():
        if key.startswith("conv1."):
            assert official_to_ours(key) is None or official_to_ours(key) not in ours
            continue
        assert torch.equal(ours[official_to_ours(key)], value), key
    assert len(ours) == len(official_sd) - 2


def test_load_official_from_path(tmp_path, official_sd):
    path = tmp_path / "official.pth"
    torch.save({"net": official_sd}, path)
    model = load_official(path)
    assert torch.equal(model.backbone.pos_embedding.detach(), official_sd["backbone.pos_embedding"])


def test_load_official_errors_name_the_key(official_sd, tmp_path):
    sd = dict(official_sd)
    del sd["backbone.transformer.layers.1.0.fn.to_qkv.weight"]
    with pytest.raises(ValueError, match=r"missing key 'backbone\.transformer\.layers\.1\.0\.fn\.to_qkv\.weight'"):
        load_official(sd)
    sd = dict(official_sd, **{"backbone.extra.weight": torch.zeros(3)})
    with pytest.raises(ValueError, match=r"unexpected key 'backbone\.extra\.weight'"):
        load_official(sd)
    sd = dict(official_sd, **{"heads.conf_predictor.1.bias": torch.zeros(2)})
    with pytest.raises(ValueError, match=r"heads\.conf_predictor\.1\.bias.*\(2,\).*\(1,\)"):
        load_official(sd)
    with pytest.raises(ValueError, match="state dict"):
        load_official([1, 2])
    with pytest.raises(FileNotFoundError):
        load_official(tmp_path / "nope.pth")


def test_to_official_round_trip(official_sd):
    back = to_official(load_official(official_sd))
    assert set(back) == set(official_sd)
    for key, value in official_sd.items():
        if not key.startswith("conv1."):
            assert torch.equal(back[key], value), key


def _compare(model, sd, proj, heads):
    model.eval()
    with torch.no_grad():
        ours = model({"proj": proj})
        ref = reference_forward(sd, proj, heads=heads)
    for key in ("conf", "cls_logits"):
        scale = ref[key].abs().max().item()
        assert torch.allclose(ours[key], ref[key], rtol=1e-4, atol=1e-5 * max(scale, 1.0)), (
            key,
            (ours[key] - ref[key]).abs().max().item(),
        )


def test_matches_reference_forward_small():
    """Small published-layout weights (same key names, smaller shapes) through both implementations."""
    names_shapes = [
        (k, tuple(v.shape), "int64" if v.dtype == torch.int64 else "float32")
        for k, v in to_official(build("proj28-gfc-t3", **SMALL)).items()
    ]
    sd = random_official_state(names_shapes, seed=2)
    model = load_official(sd, "proj28-gfc-t3", **SMALL)
    proj = torch.rand(2, 3, 384, 384, generator=torch.Generator().manual_seed(0))
    _compare(model, sd, proj, heads=SMALL["heads"])


@pytest.mark.slow
def test_matches_reference_forward_full_size(official_sd):
    model = load_official(official_sd)
    proj = torch.rand(1, 3, 1152, 1152, generator=torch.Generator().manual_seed(0))
    _compare(model, official_sd, proj, heads=16)
