"""The build table: ``names()`` and ``build(config)`` (a network name or a typed ``ModelConfig``).

Grid-seg networks are ``LaneNet``s; ``-rowref`` networks (``RowRefHeadConfig`` head, GFC backbone with
``out_conv=False``) are ``RowRefNet``s, the same trunk with the row-wise lane correlation head.

The configs themselves (one frozen dataclass per component, the defaults of every name) are klane.config.model's,
torch-free so that config files and the CLI never import torch. Only the ``build_*`` functions read configs; the
modules take typed ``__init__`` arguments.
"""

from __future__ import annotations

import importlib
from collections.abc import Collection
from typing import Any

from torch import nn

from klane.config import plugin_allowed
from klane.config.model import (
    GFCMConfig,
    GFCTConfig,
    HeadConfig,
    ModelConfig,
    PillarEncoderConfig,
    ProjectorConfig,
    RNFConfig,
    RowRefHeadConfig,
    model_config,
    network_names,
)
from klane.errors import InputError
from klane.models.backbones.gfc import GFCMixer, GFCTransformer
from klane.models.backbones.rnf import RNF
from klane.models.encoders.pillars import PillarEncoder
from klane.models.encoders.projector import ProjectorEncoder
from klane.models.heads.grid_seg import GridSegHead
from klane.models.heads.row_ref import RowRefHead
from klane.models.lane_net import LaneNet
from klane.models.row_net import RowRefNet


def names() -> list[str]:
    """Every buildable model name: ``<encoder>-<backbone>``, then ``<encoder>-gfc-<t|m><depth>-rowref``."""
    return network_names()


def build_encoder(cfg: ProjectorConfig | PillarEncoderConfig, grid_size: int):
    if isinstance(cfg, ProjectorConfig):
        encoder = ProjectorEncoder(block=cfg.block, layers=cfg.layers, width=cfg.width, out_channels=cfg.out_channels)
        return encoder, "proj"
    return PillarEncoder(in_features=cfg.in_features, out_channels=cfg.out_channels, grid_size=grid_size), "pillars"


def build_backbone(cfg: GFCTConfig | GFCMConfig | RNFConfig, in_channels: int, grid_size: int) -> nn.Module:
    if isinstance(cfg, RNFConfig):
        return RNF(in_channels=in_channels, kind=cfg.kind, blocks=cfg.blocks, widths=cfg.widths)
    gfc = {
        "in_channels": in_channels,
        "grid_size": grid_size,
        "patch_size": cfg.patch_size,
        "hidden_dim": cfg.hidden_dim,
        "depth": cfg.depth,
        "mlp_dim": cfg.mlp_dim,
        "c_out": cfg.c_out,
        "out_conv": cfg.out_conv,
    }
    if isinstance(cfg, GFCTConfig):
        return GFCTransformer(**gfc, heads=cfg.heads, dim_head=cfg.dim_head)
    return GFCMixer(**gfc, token_mlp_dim=cfg.token_mlp_dim)


def build_head(cfg: HeadConfig | RowRefHeadConfig, in_channels: int, grid_size: int) -> nn.Module:
    """The detection head of ``cfg`` on a backbone map of ``in_channels`` x ``grid_size`` x ``grid_size``."""
    if isinstance(cfg, RowRefHeadConfig):
        return RowRefHead(
            in_channels=in_channels,
            rows=grid_size,
            hidden=cfg.hidden,
            num_lanes=cfg.num_lanes,
            threshold=cfg.threshold,
            off_grid=cfg.off_grid,
            token_dim=cfg.token_dim,
            depth=cfg.depth,
            heads=cfg.heads,
            dim_head=cfg.dim_head,
            mlp_dim=cfg.mlp_dim,
            faithful=cfg.faithful,
        )
    return GridSegHead(in_channels=in_channels, hidden=cfg.hidden, num_classes=cfg.num_classes)


def build_model(cfg: ModelConfig) -> LaneNet:
    encoder, kind = build_encoder(cfg.encoder, cfg.grid_size)
    backbone = build_backbone(cfg.backbone, encoder.out_channels, cfg.grid_size)
    head = build_head(cfg.head, backbone.out_channels, cfg.grid_size)
    net = RowRefNet if isinstance(cfg.head, RowRefHeadConfig) else LaneNet
    return net(encoder=encoder, backbone=backbone, head=head, input_kind=kind, grid_size=cfg.grid_size)


def build_plugin(name: str) -> nn.Module:
    """An out-of-tree network: ``callable()`` of a ``"module:callable"`` name."""
    module_name, _, attr = name.partition(":")
    try:
        return getattr(importlib.import_module(module_name), attr)()
    except (ImportError, AttributeError, TypeError) as exc:
        raise InputError(f"model {name!r}: cannot import {attr!r} from {module_name!r} ({exc})") from None


def build(config: str | ModelConfig, *, plugins: Collection[str] = (), **fields: Any) -> nn.Module:
    """Build a network from its name (see ``names()``) or its ModelConfig, with ``fields`` set on the config
    (typed, like ``--set model.<key>``): ``build("proj28-gfc-t3")``, ``build("pillars-gfc-m5",
    backbone={"hidden_dim": 128})``, ``build("proj28-gfc-t3-rowref", head={"faithful": False})``, ``build(cfg)``.

    ``plugins``: the modules (or ``"module:callable"`` names) the caller allows to be imported, as given with
    ``klane train --plugin``; a ``"module:callable"`` name outside them is refused (never for a name read from a
    checkpoint or a run folder unless the command line named it).
    """
    if isinstance(plugins, (str, bool)):
        raise TypeError(f"plugins: expected a collection of module names, not {plugins!r}")
    cfg = model_config(config, **fields)
    if cfg.is_plugin:
        if not plugin_allowed(cfg.name, plugins):
            raise InputError(
                f"model {cfg.name!r} is an out-of-tree network; klane builds only its own networks "
                f"({', '.join(network_names()[:3])}, ...) unless the command line names the module: "
                f"--plugin {cfg.name.partition(':')[0]}"
            )
        return build_plugin(cfg.name)
    model = build_model(cfg)
    model.name = cfg.name
    model.config = cfg
    return model
