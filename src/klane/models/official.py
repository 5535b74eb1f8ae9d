"""Load checkpoints of the published K-Lane implementation: LLDN-GFC Proj28-GFC-T3 with the grid-seg head, and the
RowRef network (the same trunk with the row-wise lane correlation head, ``-rowref`` names; second part below).

The published layouts are listed key by key in tests/models/data/official-proj28-gfc-t3-seg.keys.txt and
official-proj28-gfc-t3-rowref.keys.txt. ``KEY_NAMES`` / ``ROW_KEY_NAMES`` map each published name onto ours;
``conv1.*`` (an unused 144 -> 144 conv of the published model) is knowingly ignored. Loading is strict: every
published key must map (or be ignored), every one of our keys must be filled, and every shape must match; the first
problem is named in a ValueError.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator
from pathlib import Path

import torch

from klane.config.model import GFCTConfig, ModelConfig, ProjectorConfig, RowRefHeadConfig, is_rowref
from klane.models.build import build
from klane.models.checkpoint import load_torch_file

IGNORED_PREFIXES = ("conv1.",)

# (published name, our name): prefixes, or whole keys when they don't end with "."; "{i}" stands for a block
# number. Both directions of the mapping are derived from this one table.
KEY_NAMES = (
    ("pcencoder.resnet.model.", "encoder.trunk."),
    ("pcencoder.resnet.out.", "encoder.out."),
    ("backbone.pos_embedding", "backbone.pos_embedding"),
    ("backbone.to_patch_embedding.1.", "backbone.patch_embed."),
    ("backbone.transformer.layers.{i}.0.norm.", "backbone.blocks.{i}.norm1."),
    ("backbone.transformer.layers.{i}.0.fn.to_qkv.", "backbone.blocks.{i}.attn.qkv."),
    ("backbone.transformer.layers.{i}.0.fn.to_out.0.", "backbone.blocks.{i}.attn.proj."),
    ("backbone.transformer.layers.{i}.1.norm.", "backbone.blocks.{i}.norm2."),
    ("backbone.transformer.layers.{i}.1.fn.net.0.", "backbone.blocks.{i}.ff.fc1."),
    ("backbone.transformer.layers.{i}.1.fn.net.3.", "backbone.blocks.{i}.ff.fc2."),
    ("backbone.shared_mlp.", "backbone.out_conv."),
    ("heads.conf_predictor.", "head.conf."),
    ("heads.class_predictor.", "head.cls."),
)


def _rules(pairs) -> tuple[tuple[str, str], ...]:
    """(regex, replacement) rules from (source name, target name) pairs, tried in order; the first match wins."""
    rules = []
    for source, target in pairs:
        pattern = "^" + re.escape(source).replace(re.escape("{i}"), r"(\d+)") + ("" if source.endswith(".") else "$")
        rules.append((pattern, target.replace("{i}", r"\1")))
    return tuple(rules)


KEY_RULES = _rules(KEY_NAMES)  # published name -> ours
_INVERSE = _rules((ours, official) for official, ours in KEY_NAMES)  # ours -> published, for ``to_official``


def _rename(key: str, rules) -> str | None:
    for pattern, repl in rules:
        new, n = re.subn(pattern, repl, key)
        if n:
            return new
    return None


def official_to_ours(key: str) -> str | None:
    """Our state-dict key for a published key (without "module."), or None when no rule maps it."""
    return _rename(key, KEY_RULES)


def _state_dict_of(src, where: str) -> dict:
    """The bare published state dict from a path or loaded object: {'net': sd, ...} or sd, "module." stripped."""
    if isinstance(src, (str, os.PathLike)):
        if not Path(src).is_file():
            raise FileNotFoundError(f"{src}: no such checkpoint file")
        src = load_torch_file(src)  # weights_only: a downloaded file cannot run code
    if isinstance(src, dict) and "net" in src and isinstance(src["net"], dict):
        src = src["net"]
    if not isinstance(src, dict) or not all(isinstance(k, str) for k in src):
        raise ValueError(f"{where}: expected a state dict (or a dict with it under 'net'), got {type(src).__name__}")
    if src and all(k.startswith("module.") for k in src):
        src = {k[len("module.") :]: v for k, v in src.items()}
    return src


def _shape(value) -> tuple:
    return tuple(value.shape) if hasattr(value, "shape") else ()


def convert_state_dict(
    official: dict, model: torch.nn.Module, where: str = "checkpoint", rules=KEY_RULES, inverse=_INVERSE, replayed=()
) -> dict:
    """Map a bare published state dict onto ``model``'s keys, strictly (ValueError naming the first problem).
    ``rules``/``inverse``: the layout's two name mappings; ``replayed``: our keys the checkpoint does not hold."""
    ours = model.state_dict()
    converted: dict = {}
    for key, value in official.items():
        if key.startswith(IGNORED_PREFIXES):
            continue
        new = _rename(key, rules)
        if new is None or new not in ours or new in replayed:
            raise ValueError(f"{where}: unexpected key {key!r} (not in the published {model.name} layout)")
        if _shape(value) != tuple(ours[new].shape):
            raise ValueError(
                f"{where}: key {key!r} has shape {_shape(value)}, expected {tuple(ours[new].shape)} (our {new!r})"
            )
        converted[new] = value
    for new in ours:
        if new not in converted and new not in replayed:
            missing = _rename(new, inverse) or new
            raise ValueError(f"{where}: missing key {missing!r} of the published {model.name} layout")
    return converted


def load_official(src, name: str = "proj28-gfc-t3", **fields) -> torch.nn.Module:
    """Our model ``name`` (a projector encoder with a GFC-T backbone) with the weights of a published checkpoint.

    Args:
        src: path to a .pth file, or the loaded object: a bare state dict or {'net': state_dict, ...}; keys may
            carry the "module." prefix of DataParallel.
        name: model name; fields: as for ``klane.models.build`` (e.g. smaller test configs).
    """
    if is_rowref(name):
        return load_official_rowref(src, name, **fields)
    if not (name.startswith("proj") and "-gfc-t" in name):
        raise ValueError(f"the published layout exists for projector + GFC-T models (proj28-gfc-t3), not {name!r}")
    where = str(src) if isinstance(src, (str, os.PathLike)) else "official state dict"
    official = _state_dict_of(src, where)
    with torch.device("meta"):  # no random init of 27 M values: every tensor comes from the checkpoint
        model = build(name, **fields)
    state = convert_state_dict(official, model, where)
    model.load_state_dict({k: torch.as_tensor(v).clone() for k, v in state.items()}, strict=True, assign=True)
    return model


def to_official(model: torch.nn.Module) -> dict:
    """Our projector + GFC-T model's state dict in the published layout (conv1.* filled with zeros; a RowRef
    network's lane embeddings are left out, as a published checkpoint leaves them)."""
    row = getattr(model, "name", "").endswith("-rowref")
    inverse, skip = (_ROW_INVERSE, REPLAYED) if row else (_INVERSE, ())
    out = {"conv1.weight": torch.zeros(144, 144, 3, 3), "conv1.bias": torch.zeros(144)}
    for key, value in model.state_dict().items():
        if key in skip:
            continue
        new = _rename(key, inverse)
        if new is None:
            raise ValueError(f"{key!r} has no published counterpart")
        out[new] = value.clone()
    return out


# ================================================================ the published RowRef network
# configs/Proj28_GFC-T3_RowRef_82_73.py of the published devkit (head ``RowSharNotReducRef``), the checkpoint its
# validation script loads by default; ``load_official(src, name="proj28-gfc-t3-rowref")`` dispatches here. Strict
# like the grid-seg loader above (``convert_state_dict`` with the RowRef rules); the file is read like every torch
# file, through ``klane.models.checkpoint.load_torch_file`` (weights_only=True).
#
# Our one key the checkpoint cannot fill is ``head.lane_embeddings``: the published emb_0..5 are created as
# ``nn.Parameter(torch.randn(1024)).cuda()``, plain tensors that are neither saved nor trained, so a published run
# draws them anew at construction, after ``torch.manual_seed(2021)`` (its Runner seeds before ``build_net``).
# ``published_lane_embeddings`` replays that: the same random calls, in the published construction order, on a
# private generator (``published_draws`` lists them). What a published run draws before emb_0:
#
# 1. ``Detector.conv1`` = Conv2d(144, 144, 3, 3): kaiming-uniform weight, uniform bias.
# 2. The projector's ResNet, in construction order: the stem conv, then per layer the downsample conv (built before
#    the layer's first block) and each block's convs (all kaiming-uniform, no biases; BatchNorm draws nothing);
#    then the ResNet's init loop re-draws every Conv2d weight with kaiming-normal in ``modules()`` order (each block's
#    convs, then its downsample conv); then the 1x1 ``out`` conv (kaiming-uniform, built after that loop).
# 3. The GFC-T backbone (VitSegNet): patch Linear (weight, bias), ``pos_embedding`` (randn), then per block the
#    bias-free q/k/v Linear, the output Linear, the two FF Linears (LayerNorms draw nothing; no shared_mlp).
# 4. The head: per lane i, ext_i (Conv1d, BN, Conv1d -> 2) then cls_i (Conv1d, BN, Conv1d -> 144), then the
#    ``to_token`` Linear; then emb_0..emb_5, one ``torch.randn(1024)`` each.

PUBLISHED_SEED = 2021  # the published config's ``seed``, set by its Runner before build_net
REPLAYED = ("head.lane_embeddings",)  # ours, not in a published checkpoint: replayed

# (published name, our name): the encoder and GFC-T entries of the grid-seg table (the RowRef backbone has no
# shared_mlp), then the row head. "{i}" stands for a lane or block number.
ROW_KEY_NAMES = tuple(
    (official, ours) for official, ours in KEY_NAMES if not official.startswith(("heads.", "backbone.shared"))
) + (
    ("heads.ext_{i}.", "head.stage1.ext.{i}."),
    ("heads.cls_{i}.", "head.stage1.cls.{i}."),
    ("heads.to_token.1.", "head.to_token."),
    ("heads.tr_lane_correlator.0.layers.{i}.0.norm.", "head.correlator.blocks.{i}.norm1."),
    ("heads.tr_lane_correlator.0.layers.{i}.0.fn.to_qkv.", "head.correlator.blocks.{i}.attn.qkv."),
    ("heads.tr_lane_correlator.0.layers.{i}.0.fn.to_out.0.", "head.correlator.blocks.{i}.attn.proj."),
    ("heads.tr_lane_correlator.0.layers.{i}.1.norm.", "head.correlator.blocks.{i}.norm2."),
    ("heads.tr_lane_correlator.0.layers.{i}.1.fn.net.0.", "head.correlator.blocks.{i}.ff.fc1."),
    ("heads.tr_lane_correlator.0.layers.{i}.1.fn.net.3.", "head.correlator.blocks.{i}.ff.fc2."),
    ("heads.tr_lane_correlator.1.", "head.correlator.norm."),
    ("heads.tr_lane_correlator.2.", "head.correlator.out."),
    ("heads.ext2_{i}.", "head.stage2.ext.{i}."),
    ("heads.cls2_{i}.", "head.stage2.cls.{i}."),
)
ROW_KEY_RULES = _rules(ROW_KEY_NAMES)  # published name -> ours
_ROW_INVERSE = _rules((ours, official) for official, ours in ROW_KEY_NAMES)  # ours -> published


def row_official_to_ours(key: str) -> str | None:
    """Our state-dict key for a published RowRef key (without "module."), or None when no rule maps it."""
    return _rename(key, ROW_KEY_RULES)


# ---------------------------------------------------------------- the replayed embeddings
def _linear(fan_in: int, fan_out: int, bias: bool = True) -> Iterator[tuple[str, int]]:
    """nn.Linear / Conv reset_parameters: kaiming-uniform weight, then a uniform bias."""
    yield "uniform", fan_out * fan_in
    if bias:
        yield "uniform", fan_out


def _resnet_draws(enc: ProjectorConfig) -> Iterator[tuple[str, int]]:
    """The published ResNet (stem + layer1..3, layer3 dilated) and its kaiming-normal init loop, then ``out``."""
    expansion = 4 if enc.block == "bottleneck" else 1
    built: list[int] = [enc.width * 3 * 7 * 7]  # conv weight sizes in construction order
    init: list[int] = [built[0]]  # ... and in modules() order
    c_in = enc.width
    for planes, blocks, stride in zip((enc.width, 2 * enc.width, 4 * enc.width), enc.layers, (1, 2, 1), strict=True):
        # layer3's stride 2 is replaced by dilation, which leaves stride 1 (the downsample test sees stride 1)
        downsample = [c_in * planes * expansion] if stride != 1 or c_in != planes * expansion else []
        for b in range(blocks):
            c = c_in if b == 0 else planes * expansion
            if expansion == 1:
                convs = [c * planes * 9, planes * planes * 9]
            else:
                convs = [c * planes, planes * planes * 9, planes * planes * expansion]
            extra = downsample if b == 0 else []
            built += extra + convs  # the downsample is built before the block
            init += convs + extra  # ... and registered after the block's convs
        c_in = planes * expansion
    yield from (("uniform", n) for n in built)
    yield from (("normal", n) for n in init)
    yield "uniform", c_in * enc.out_channels  # ResNetWrapper.out, 1x1 without bias


def published_draws(cfg: ModelConfig) -> list[tuple[str, int]]:
    """(routine, number of values) of every random call a published run makes before emb_0, in order (see the
    module docstring); ``routine`` is "uniform" (kaiming-uniform and bias inits) or "normal" (kaiming-normal,
    randn). ValueError for a network the published code does not build (only projector + GFC-T + RowRef)."""
    enc, bb, head = cfg.encoder, cfg.backbone, cfg.head
    published = isinstance(enc, ProjectorConfig) and isinstance(bb, GFCTConfig) and isinstance(head, RowRefHeadConfig)
    if not published:
        raise ValueError(f"the published RowRef layout exists for projector + GFC-T networks, not {cfg.name!r}")
    g, p = cfg.grid_size, bb.patch_size
    draws = [*_linear(144 * 3 * 3, 144)]  # Detector.conv1, built first and never used
    draws += _resnet_draws(enc)
    draws += _linear(p * p * enc.out_channels, bb.hidden_dim)
    draws.append(("normal", (g // p) ** 2 * bb.hidden_dim))  # pos_embedding = randn(1, L, N_h)
    inner = bb.heads * bb.dim_head
    for _ in range(bb.depth):
        draws += _linear(bb.hidden_dim, 3 * inner, bias=False)
        if not (bb.heads == 1 and bb.dim_head == bb.hidden_dim):  # else to_out is an Identity
            draws += _linear(inner, bb.hidden_dim)
        draws += [*_linear(bb.hidden_dim, bb.mlp_dim), *_linear(bb.mlp_dim, bb.hidden_dim)]
    rows_in = bb.hidden_dim // (p * p) * g  # F * G
    for _ in range(head.num_lanes):
        draws += [*_linear(rows_in, head.hidden), *_linear(head.hidden, 2)]  # ext_i
        draws += [*_linear(rows_in, head.hidden), *_linear(head.hidden, g)]  # cls_i
    draws += _linear(rows_in * (2 * head.off_grid + 1), head.token_dim)  # to_token
    return draws


def published_lane_embeddings(cfg: ModelConfig, seed: int = PUBLISHED_SEED) -> torch.Tensor:
    """(K, T) float32: the emb_0..emb_{K-1} a published run of ``cfg`` draws after ``torch.manual_seed(seed)``.

    The draws run on a private generator seeded like the published default one, into a scratch buffer (the
    values before the embeddings are thrown away), so the global RNG is untouched.
    """
    draws = published_draws(cfg)
    gen = torch.Generator().manual_seed(seed)
    scratch = torch.empty(max(n for _, n in draws), device="cpu")
    for routine, n in draws:
        view = scratch[:n]
        view.uniform_(generator=gen) if routine == "uniform" else view.normal_(generator=gen)
    return torch.stack([torch.randn(cfg.head.token_dim, generator=gen) for _ in range(cfg.head.num_lanes)])


# ---------------------------------------------------------------- loading
def load_official_rowref(src, name: str = "proj28-gfc-t3-rowref", **fields) -> torch.nn.Module:
    """Our RowRef network ``name`` with the weights of a published checkpoint and the replayed lane embeddings.

    Args:
        src: path to a .pth file, or the loaded object: a bare state dict or {'net': state_dict, ...}; keys may
            carry the "module." prefix of DataParallel.
        name: a projector + GFC-T ``-rowref`` model name; fields: as for ``klane.models.build``, e.g.
            ``head={"faithful": False}`` to write back every row (``model.config.head.faithful``, which a
            checkpoint's config records).
    """
    where = str(src) if isinstance(src, (str, os.PathLike)) else "official state dict"
    with torch.device("meta"):  # no random init of 58 M values: every tensor comes from the checkpoint
        model = build(name, **fields)
    embeddings = published_lane_embeddings(model.config)  # ValueError first for a layout that cannot be published
    official = _state_dict_of(src, where)
    state = convert_state_dict(official, model, where, ROW_KEY_RULES, _ROW_INVERSE, REPLAYED)
    state = {k: torch.as_tensor(v).clone() for k, v in state.items()}
    state[REPLAYED[0]] = embeddings
    model.load_state_dict(state, strict=True, assign=True)
    return model


def published_parameter_count(keys: list[tuple[str, tuple, str]]) -> int:
    """Parameters of a published key list (name, shape, dtype) that the published forward uses: everything but
    BatchNorm buffers and the ignored ``conv1.*``."""
    return sum(
        math.prod(shape)
        for key, shape, _ in keys
        if not key.startswith(IGNORED_PREFIXES) and not key.endswith(("running_mean", "running_var", "tracked"))
    )
