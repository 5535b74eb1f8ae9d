"""Typed network configs (no torch): one frozen dataclass per component, nested in ``ModelConfig``, and the
defaults of every network name. ``klane.models.build`` turns a ModelConfig into a LaneNet.

A name is ``<encoder>-<backbone>``: encoders proj14, proj28, proj41, pillars; backbones gfc-t1/3/5, gfc-m1/3/5,
rnf-s8/13/23, rnf-d8/13/23, rnf-c8/13/23 (grid-segmentation head), or ``<encoder>-gfc-<t|m><depth>-rowref``: the
row-wise lane correlation head (``RowRefHeadConfig``) on the GFC map without its 1x1 conv (``out_conv=False``; the
published RowRef network is proj28-gfc-t3-rowref). ``ModelConfig.named(name)`` gives its defaults; any field can then be
set like every other config key (``--set model.backbone.depth=5``, ``model_config(name, backbone={"depth": 5})``).
A ``"module:callable"`` name is an out-of-tree network built by ``callable()`` (training plugins and tests).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from klane.config.fields import from_dict, set_fields
from klane.constants import GRID_ROWS, NUM_CLASSES, NUM_LANES
from klane.errors import ConfigKeyError, InputError

RNF_BLOCKS = {8: (1, 0, 0, 0, 0), 13: (1, 1, 1, 1, 0), 23: (1, 2, 2, 2, 2)}  # residual blocks per RNF stage


def _positive(cfg: Any, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        values = value if isinstance(value, tuple) else (value,)
        if any(v is not None and v < 1 for v in values):
            what = "positive ints" if isinstance(value, tuple) else "a positive int"
            raise InputError(f"{type(cfg).__name__}.{name} = {value!r}: expected {what}")


@dataclass(frozen=True)
class ProjectorConfig:
    """Point projector ProjN (ResNet trunk cut at 1/8, 1x1 conv to ``out_channels``)."""

    block: str = "basic"
    layers: tuple[int, int, int] = (3, 4, 6)
    width: int = 64
    out_channels: int = 64

    def __post_init__(self) -> None:
        if self.block not in ("basic", "bottleneck"):
            raise InputError(f"ProjectorConfig.block = {self.block!r}: expected 'basic' or 'bottleneck'")
        if any(n < 0 for n in self.layers):
            raise InputError(f"ProjectorConfig.layers = {self.layers!r}: expected values >= 0")
        _positive(self, "width", "out_channels")


@dataclass(frozen=True)
class PillarEncoderConfig:
    """PointPillars-style encoder (linear 7 -> C, BN, ReLU, max, scatter)."""

    in_features: int = 7
    out_channels: int = 64

    def __post_init__(self) -> None:
        _positive(self, "in_features", "out_channels")


@dataclass(frozen=True)
class GFCTConfig:
    """GFC-T (ViT-style correlator); ``out_conv`` False drops the final 1x1 conv (the output is then the unflattened
    N_h / p^2-channel token map, ``c_out`` unused: the RowRef networks)."""

    depth: int = 3
    patch_size: int = 8
    hidden_dim: int = 512
    heads: int = 16
    dim_head: int = 64
    mlp_dim: int = 2048
    c_out: int = 1024
    out_conv: bool = True

    def __post_init__(self) -> None:
        _positive(self, *(f.name for f in dataclasses.fields(self) if f.name != "out_conv"))


@dataclass(frozen=True)
class GFCMConfig:
    """GFC-M (MLP-Mixer correlator); ``token_mlp_dim`` None = 4 x number of patches (1296 for 324); ``out_conv`` as
    for GFCTConfig."""

    depth: int = 3
    patch_size: int = 8
    hidden_dim: int = 512
    token_mlp_dim: int | None = None
    mlp_dim: int = 2048
    c_out: int = 1024
    out_conv: bool = True

    def __post_init__(self) -> None:
        _positive(self, *(f.name for f in dataclasses.fields(self) if f.name != "out_conv"))


@dataclass(frozen=True)
class RNFConfig:
    """RNF CNN backbone: kind "s" | "d" | "c", residual blocks per stage, stage widths."""

    kind: str = "s"
    blocks: tuple[int, ...] = (1, 2, 2, 2, 2)
    widths: tuple[int, int, int, int, int] = (64, 64, 128, 256, 256)

    def __post_init__(self) -> None:
        if self.kind not in ("s", "d", "c"):
            raise InputError(f"RNFConfig.kind = {self.kind!r}: expected 's', 'd' or 'c'")
        if any(n < 0 for n in self.blocks):
            raise InputError(f"RNFConfig.blocks = {self.blocks!r}: expected values >= 0")
        _positive(self, "widths")


@dataclass(frozen=True)
class HeadConfig:
    """Grid-segmentation head; ``hidden`` None = 2 x input channels."""

    hidden: int | None = None
    num_classes: int = NUM_CLASSES

    def __post_init__(self) -> None:
        _positive(self, "hidden", "num_classes")


@dataclass(frozen=True)
class RowRefHeadConfig:
    """Row-wise lane correlation head (the published ``RowSharNotReducRef`` defaults): per lane a row-existence and
    a row-column branch (``hidden`` wide), a lane-correlation Transformer over ``token_dim``-wide lane tokens built
    from the stage-1 columns +- ``off_grid`` cells, and the stage-2 branches. ``threshold``: the stage-1 existence
    probability above which a lane's row is written back.

    ``faithful`` True keeps the published write-back quirk (the k-th existing lane of a frame is written back in
    rows 0 .. G-2-k only), so that published weights give the published outputs; False writes back every row (for
    new training). It is a field of the checkpoint's config, so a checkpoint keeps the choice it was trained with.
    """

    hidden: int = 512
    num_lanes: int = NUM_LANES
    threshold: float = 0.3
    off_grid: int = 2
    token_dim: int = 1024
    depth: int = 1
    heads: int = 16
    dim_head: int = 64
    mlp_dim: int = 2048
    faithful: bool = True

    def __post_init__(self) -> None:
        _positive(self, "hidden", "num_lanes", "token_dim", "depth", "heads", "dim_head", "mlp_dim")
        if not 0.0 <= self.threshold <= 1.0:
            raise InputError(f"RowRefHeadConfig.threshold = {self.threshold!r}: expected a probability in [0, 1]")
        if self.off_grid < 0:
            raise InputError(f"RowRefHeadConfig.off_grid = {self.off_grid!r}: expected an int >= 0")


ENCODERS = {
    "proj14": ProjectorConfig(block="basic", layers=(2, 2, 2)),
    "proj28": ProjectorConfig(block="basic", layers=(3, 4, 6)),
    "proj41": ProjectorConfig(block="bottleneck", layers=(3, 4, 6)),
    "pillars": PillarEncoderConfig(),
}
BACKBONES = {
    **{f"gfc-t{d}": GFCTConfig(depth=d) for d in (1, 3, 5)},
    **{f"gfc-m{d}": GFCMConfig(depth=d) for d in (1, 3, 5)},
    **{f"rnf-{k}{d}": RNFConfig(kind=k, blocks=RNF_BLOCKS[d]) for k in ("s", "d", "c") for d in (8, 13, 23)},
}


ROW_SUFFIX = "-rowref"  # <encoder>-<gfc backbone>-rowref: the row-wise head on the GFC map without its 1x1 conv


def network_names() -> list[str]:
    """Every buildable network name: ``<encoder>-<backbone>`` (grid-seg head), then the ``-rowref`` networks."""
    grid = [f"{e}-{b}" for e in ENCODERS for b in BACKBONES]
    return grid + [f"{e}-{b}{ROW_SUFFIX}" for e in ENCODERS for b in BACKBONES if b.startswith("gfc-")]


def split_name(name: str) -> tuple[str, str]:
    """(encoder, backbone) of a network name (lower case; a RowRef backbone keeps its "-rowref"), InputError
    listing the names when it is unknown."""
    encoder, _, backbone = name.lower().partition("-")
    grid_backbone = backbone.removesuffix(ROW_SUFFIX) if backbone.startswith("gfc-") else backbone
    if encoder not in ENCODERS or grid_backbone not in BACKBONES:
        raise InputError(f"unknown model {name!r}; choose from {', '.join(network_names())}")
    return encoder, backbone


def is_rowref(name: str) -> bool:
    """Whether network ``name`` has the row-wise head (a ``-rowref`` name)."""
    return name.lower().endswith(ROW_SUFFIX)


def _defaults(backbone: str) -> tuple[GFCTConfig | GFCMConfig | RNFConfig, HeadConfig | RowRefHeadConfig]:
    """The backbone and head defaults of a backbone name as ``split_name`` gives it."""
    if backbone.endswith(ROW_SUFFIX):
        return dataclasses.replace(BACKBONES[backbone.removesuffix(ROW_SUFFIX)], out_conv=False), RowRefHeadConfig()
    return BACKBONES[backbone], HeadConfig()


@dataclass(frozen=True)
class ModelConfig:
    """Which network and every size of it. ``name`` picks the variant (setting it starts from that network's
    defaults); the component configs must be of the name's kinds."""

    name: str = "proj28-gfc-t3"
    encoder: ProjectorConfig | PillarEncoderConfig = field(default_factory=ProjectorConfig)
    backbone: GFCTConfig | GFCMConfig | RNFConfig = field(default_factory=GFCTConfig)
    head: HeadConfig | RowRefHeadConfig = field(default_factory=HeadConfig)
    grid_size: int = GRID_ROWS

    def __post_init__(self) -> None:
        _positive(self, "grid_size")
        if self.is_plugin:
            return
        enc, bb = split_name(self.name)
        backbone, head = _defaults(bb)
        for part, want in (("encoder", ENCODERS[enc]), ("backbone", backbone), ("head", head)):
            if type(getattr(self, part)) is not type(want):
                raise InputError(
                    f"model {self.name!r}: {part} is a {type(getattr(self, part)).__name__}, "
                    f"expected a {type(want).__name__}"
                )
        if isinstance(head, RowRefHeadConfig) and self.backbone.out_conv:
            raise InputError(
                f"model {self.name!r}: backbone.out_conv must be False (the row-wise head reads the GFC "
                "map without its 1x1 conv)"
            )

    @property
    def is_plugin(self) -> bool:
        """An out-of-tree ``module:callable`` network (its component configs are unused)."""
        return ":" in self.name

    @classmethod
    def named(cls, name: str) -> ModelConfig:
        """The defaults of network ``name`` (see ``network_names()``), or a ``module:callable`` plugin."""
        if ":" in name:
            return cls(name=name)
        enc, bb = split_name(name)
        backbone, head = _defaults(bb)
        return cls(name=f"{enc}-{bb}", encoder=ENCODERS[enc], backbone=backbone, head=head)

    @staticmethod
    def upgrade_dict(data: Mapping[str, Any]) -> Mapping[str, Any]:
        """A klane 0.1 model config ({"name", "overrides": flat keys}) as this version's nested keys."""
        if "overrides" not in data or not set(data) <= {"name", "overrides"}:
            return data
        overrides = data["overrides"] or {}
        if ":" in str(data.get("name", "")):
            return {"name": data["name"]}  # 0.1 passed plugin overrides as keyword arguments; plugins now take none
        out: dict[str, Any] = {"name": data["name"]}
        for key, value in overrides.items():
            if key not in _V01_OVERRIDES:
                raise InputError(f"klane 0.1 model override {key!r} is unknown; known: {sorted(_V01_OVERRIDES)}")
            section, name = _V01_OVERRIDES[key]
            if section is None:
                out[name] = value
            else:
                out.setdefault(section, {})[name] = value
        return out


# klane 0.1 wrote model configs as {"name", "overrides"} with these flat keys (read, never written).
_V01_OVERRIDES = {
    "encoder_channels": ("encoder", "out_channels"),
    "encoder_width": ("encoder", "width"),
    "proj_blocks": ("encoder", "layers"),
    "depth": ("backbone", "depth"),
    "patch_size": ("backbone", "patch_size"),
    "hidden_dim": ("backbone", "hidden_dim"),
    "heads": ("backbone", "heads"),
    "dim_head": ("backbone", "dim_head"),
    "mlp_dim": ("backbone", "mlp_dim"),
    "token_mlp_dim": ("backbone", "token_mlp_dim"),
    "c_out": ("backbone", "c_out"),
    "rnf_blocks": ("backbone", "blocks"),
    "rnf_widths": ("backbone", "widths"),
    "head_hidden": ("head", "hidden"),
    "grid_size": (None, "grid_size"),
}


def model_config(name: str | ModelConfig, **fields: Any) -> ModelConfig:
    """The config of network ``name`` (or a given ModelConfig) with ``fields`` set, typed like ``--set``:
    ``model_config("pillars-gfc-m5", backbone={"hidden_dim": 128}, grid_size=144)``.

    klane 0.1's flat keywords (``hidden_dim=128``, ``encoder_width=8``, ...) still work: they are converted through
    the 0.1 table, as 0.1 checkpoints are.
    """
    base = name if isinstance(name, ModelConfig) else ModelConfig.named(name)
    native = {f.name for f in dataclasses.fields(ModelConfig)}
    legacy = {k: v for k, v in fields.items() if k not in native}
    for key in legacy:
        if key not in _V01_OVERRIDES:
            raise ConfigKeyError(
                f"unknown model override {key!r}; choose from ModelConfig fields {sorted(native)} "
                f"or the flat keys {sorted(_V01_OVERRIDES)}"
            )
    cfg = set_fields(base, {k: v for k, v in fields.items() if k in native}, option="model")
    for key, value in legacy.items():
        section, field_name = _V01_OVERRIDES[key]
        try:
            cfg = set_fields(cfg, {f"{section}.{field_name}": value}, option="model")
        except ConfigKeyError:
            part = getattr(cfg, section)
            raise ConfigKeyError(
                f"override {key!r} does not apply to {cfg.name!r} ({section} {type(part).__name__})"
            ) from None
    return cfg


def model_config_from_dict(data: Any, where: str = "config['model']") -> ModelConfig:
    """A checkpoint's or config.json's model section (this version's or klane 0.1's) as a ModelConfig."""
    return from_dict(ModelConfig, data, where)
