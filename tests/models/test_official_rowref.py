"""Loading the published RowRef checkpoint (Proj28_GFC-T3_RowRef_82_73): strict key mapping, the replayed lane
embeddings, the published parameter count, the whole forward against the published implementation, the CLI."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path

import pytest
import torch

from klane.cli import main
from klane.compat import load_official, to_official
from klane.models import build, count_parameters, load_checkpoint, model_config
from klane.models.official import (
    published_draws,
    published_lane_embeddings,
    published_parameter_count,
    row_official_to_ours,
)
from tests.models.reference import random_official_state, read_key_list, reference_gfc_map
from tests.models.reference_rowref import published_construction_embeddings, reference_row_head
from tests.models.test_rowref import NAME, SMALL, shaped_official_state, small

LOCAL_KEYS = Path(__file__).parent / "data" / "official-proj28-gfc-t3-rowref.keys.txt"
KEYS = read_key_list(LOCAL_KEYS)


@pytest.fixture(scope="module")
def official_sd():
    """Random tensors with the names and shapes of the published key list (58.5 M values)."""
    return random_official_state(KEYS, seed=7)


# SHA-256 of the published checkpoint's key list as listed from the released file: an edit of the copy in tests/
# (what every test here reads) fails here instead of silently changing what the tests check against.
KEYS_SHA256 = "7c7665e6e239c78d09d3e116c94ab12e824a61db3a0a1860f7b735908cf9d53f"


def test_key_list_is_the_published_one():
    assert hashlib.sha256(LOCAL_KEYS.read_bytes()).hexdigest() == KEYS_SHA256
    assert len(KEYS) == 446 and len({key for key, _, _ in KEYS}) == 446
    assert sum(math.prod(shape) for _, shape, _ in KEYS) == 58_563_293  # values of the 446 keys (below)


def test_published_parameter_count():
    """58,342,040 = the key list's 58,528,808 parameter values (446 keys hold 58,563,293 values; 34,485 of them
    are the buffers of its 53 BatchNorms: running mean, running var, num_batches_tracked) minus what the
    published Detector builds and never uses: conv1 = Conv2d(144, 144, 3, 3), 144*144*3*3 + 144 = 186,768.
    The emb_0..5 are not in it (plain tensors, never saved nor trained; ours are a buffer)."""
    values = sum(math.prod(shape) for _, shape, _ in KEYS)
    buffers = [(k, shape) for k, shape, _ in KEYS if k.endswith(("running_mean", "running_var", "tracked"))]
    conv1 = sum(math.prod(shape) for k, shape, _ in KEYS if k.startswith("conv1."))
    assert values == 58_563_293 and len(buffers) == 3 * 53 and conv1 == 144 * 144 * 9 + 144 == 186_768
    assert values - sum(math.prod(s) for _, s in buffers) == 58_528_808
    assert 58_528_808 - conv1 == 58_342_040
    assert published_parameter_count(KEYS) == 58_342_040
    with torch.device("meta"):
        model = build(NAME)
    assert count_parameters(model) == 58_342_040 == count_parameters(model, trainable_only=True)


@pytest.mark.slow  # ~2.8 s
@pytest.mark.parametrize("wrap", ["bare", "net", "module", "net+module"])
def test_synthetic_published_checkpoint_loads_strictly_and_runs(official_sd, wrap):
    sd = {("module." + k if "module" in wrap else k): v for k, v in official_sd.items()}
    model = load_official({"net": sd, "epoch": 34} if "net" in wrap else sd, name=NAME)
    ours = model.state_dict()
    for key, value in official_sd.items():
        if not key.startswith("conv1."):
            assert torch.equal(ours[row_official_to_ours(key)], value), key
    assert len(ours) == len(official_sd) - 2 + 1  # minus conv1.*, plus the replayed lane embeddings
    assert torch.equal(model.head.lane_embeddings, published_lane_embeddings(model_config(NAME)))
    assert model.config.head.faithful is True and model.head.faithful
    if wrap == "bare":  # backbone + head at full size on a random encoder map (the encoder is the slow part)
        model.eval()
        with torch.no_grad():
            raw = model.head(model.backbone(torch.randn(1, 64, 144, 144, generator=torch.Generator().manual_seed(0))))
        assert raw["ext2"].shape == (1, 6, 144, 2) and torch.isfinite(raw["cls2"]).all()


def test_replayed_embeddings_are_the_published_draws():
    """Our replay (a list of random calls on a private generator) equals building the published Detector's
    modules in its order after torch.manual_seed(2021), full size and a small bottleneck variant."""
    assert torch.equal(published_lane_embeddings(model_config(NAME)), published_construction_embeddings())
    fields = {
        "encoder": {"width": 8, "layers": (2, 1, 2), "out_channels": 16},
        "grid_size": 48,
        "backbone": {"hidden_dim": 128, "depth": 2, "heads": 4, "mlp_dim": 64},
        "head": {"hidden": 32, "token_dim": 40, "off_grid": 1},
    }
    expected = published_construction_embeddings(
        block="bottleneck",
        layers=(2, 1, 2),
        width=8,
        enc_out=16,
        grid=48,
        dim=128,
        depth=2,
        heads=4,
        mlp=64,
        row_hidden=32,
        off_grid=1,
        token_dim=40,
    )
    assert torch.equal(published_lane_embeddings(model_config("proj41-gfc-t3-rowref", **fields)), expected)
    state = torch.random.get_rng_state()
    published_lane_embeddings(model_config(NAME))
    assert torch.equal(torch.random.get_rng_state(), state)  # the global RNG is untouched
    assert published_draws(model_config(NAME))[0] == ("uniform", 144 * 144 * 9)  # Detector.conv1 first
    with pytest.raises(ValueError, match="projector \\+ GFC-T"):
        published_draws(model_config("pillars-gfc-t3-rowref"))


@pytest.mark.slow  # ~1.5 s
def test_strict_loading_errors_name_the_key(official_sd, tmp_path):
    sd = dict(official_sd)
    del sd["heads.tr_lane_correlator.0.layers.0.1.fn.net.3.bias"]
    with pytest.raises(ValueError, match=r"missing key 'heads\.tr_lane_correlator\.0\.layers\.0\.1\.fn\.net\.3\.bias'"):
        load_official(sd, NAME)
    sd = dict(official_sd, **{"heads.emb_0": torch.zeros(1024)})
    with pytest.raises(ValueError, match=r"unexpected key 'heads\.emb_0'"):
        load_official(sd, NAME)
    sd = dict(official_sd, **{"head.lane_embeddings": torch.zeros(6, 1024)})  # ours, not a published key
    with pytest.raises(ValueError, match=r"unexpected key 'head\.lane_embeddings'"):
        load_official(sd, NAME)
    sd = dict(official_sd, **{"heads.cls2_5.2.weight": torch.zeros(143, 512, 1)})
    with pytest.raises(
        ValueError, match=r"'heads\.cls2_5\.2\.weight' has shape \(143, 512, 1\), expected \(144, 512, 1\)"
    ):
        load_official(sd, NAME)
    grid_sd = random_official_state(
        read_key_list(Path(__file__).parent / "data" / "official-proj28-gfc-t3-seg.keys.txt")
    )
    with pytest.raises(ValueError, match=r"unexpected key 'backbone\.shared_mlp\.weight'"):
        load_official(grid_sd, NAME)  # a grid-seg checkpoint given as RowRef
    with pytest.raises(ValueError, match="projector \\+ GFC-T"):
        load_official(official_sd, "proj28-gfc-m3-rowref")
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        load_official(tmp_path / "nope.pth", NAME)


class _NotATensor:
    pass


def test_loading_a_file_uses_weights_only(tmp_path):
    sd = shaped_official_state(seed=1)
    path = tmp_path / "rowref.pth"
    torch.save({"net": sd, "epoch": 3, "optim": {"state": {}, "param_groups": [{"lr": 1e-4}]}}, path)
    model = load_official(path, NAME, **small(faithful=False))
    assert model.head.faithful is False and model.config.head.faithful is False
    assert torch.equal(model.head.to_token.weight, sd["heads.to_token.1.weight"])
    evil = tmp_path / "pickled.pth"
    torch.save({"net": sd, "obj": _NotATensor()}, evil)  # needs full unpickling: refused
    with pytest.raises(ValueError, match=f"{evil}: refused: loading it would call .*_NotATensor"):
        load_official(evil, NAME, **SMALL)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="junk.pth"):
        load_official(junk, NAME, **SMALL)


def test_to_official_round_trip():
    sd = shaped_official_state(seed=2)
    back = to_official(load_official(sd, NAME, **SMALL))
    assert set(back) == set(sd)
    assert all(torch.equal(back[k], v) for k, v in sd.items() if not k.startswith("conv1."))


@pytest.mark.parametrize("faithful", [True, False])
def test_whole_network_matches_the_published_forward_small(faithful):
    """Encoder + GFC-T + RowRef head from a small published-layout state dict vs the published forward (plain
    re-implementations in tests/models/reference*.py), on the replayed embeddings."""
    sd = shaped_official_state(seed=3)
    model = load_official(sd, NAME, **small(faithful=faithful)).eval()
    proj = torch.rand(2, 3, 8 * SMALL["grid_size"], 8 * SMALL["grid_size"], generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        out = model({"proj": proj})
        fmap = reference_gfc_map(sd, proj, heads=SMALL["backbone"]["heads"], patch=SMALL["backbone"]["patch_size"])
        ref = reference_row_head(sd, fmap, published_lane_embeddings(model.config), faithful, SMALL["head"]["heads"])
    _assert_matches(out, ref)


def _assert_matches(out: dict, ref: dict) -> None:
    conf, cls = (torch.tensor(a, dtype=torch.float32).flip(-2, -1) for a in ref["decoded"])
    assert torch.equal(out["conf"], conf)
    lane = conf.bool()
    assert torch.equal(out["cls_logits"].argmax(1)[lane], cls.argmax(1)[lane])  # the published lane ids
    k = out["row_ext"].shape[1]
    ext2 = torch.stack([ref[f"ext2_{i}"][..., 0] for i in range(k)], 1).flip(-1)  # label orientation
    cls2 = torch.stack([ref[f"cls2_{i}"] for i in range(k)], 1).flip(-2, -1)
    torch.testing.assert_close(out["row_ext"], ext2, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(out["row_cls"], cls2, rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_whole_network_matches_the_published_forward_full_size(official_sd):
    model = load_official(official_sd, NAME).eval()
    proj = torch.rand(1, 3, 1152, 1152, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        out = model({"proj": proj})
        fused = model.fuse()({"proj": proj})
        fmap = reference_gfc_map(official_sd, proj)
        ref = reference_row_head(official_sd, fmap, model.head.lane_embeddings, True)
    _assert_matches(out, ref)
    assert torch.equal(fused["conf"], out["conf"])


@pytest.mark.slow  # ~2.8 s
def test_convert_official_rowref(tmp_path, capsys):
    sd = random_official_state(KEYS, seed=5)
    src, dst = tmp_path / "Proj28_GFC-T3_RowRef_82_73.pth", tmp_path / "rowref.pt"
    torch.save({"net": {"module." + k: v for k, v in sd.items()}, "epoch": 34}, src)
    assert main(["convert-official", str(src), str(dst), "--name", NAME]) == 0
    assert "proj28-gfc-t3-rowref" in capsys.readouterr().out
    model, ckpt = load_checkpoint(dst)
    assert ckpt["config"]["model"] == dataclasses.asdict(model_config(NAME))  # head.faithful recorded: True
    assert model.head.faithful is True
    assert torch.equal(model.head.stage2.cls[5][2].weight, sd["heads.cls2_5.2.weight"])
    assert torch.equal(model.head.lane_embeddings, published_lane_embeddings(model_config(NAME)))
    assert main(["convert-official", str(src), str(tmp_path / "x.pt"), "--name", "proj28-gfc-t3"]) == 2
    assert "unexpected key 'heads.ext_0.0.weight'" in capsys.readouterr().err
    assert main(["convert-official", str(src), str(tmp_path / "y.pt"), "--name", "proj99-rowref"]) == 2
    assert "unknown model" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists() and not (tmp_path / "y.pt").exists()
