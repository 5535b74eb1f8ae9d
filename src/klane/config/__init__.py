"""Experiment configuration: frozen dataclasses, Python presets, ``--set key=value`` overrides (no torch).

A preset is a Python file in ``klane/presets/`` (or any path to a ``.py`` file) defining ``config()`` that returns
an :class:`ExperimentConfig`. Defaults live in the dataclasses below and nowhere else.

    cfg = load_preset("proj28-gfc-t3")
    cfg = apply_overrides(cfg, ["train.lr=3e-4", "model.backbone.hidden_dim=128"])

The network's own config (``ModelConfig`` and its components) is klane.config.model's; the one type checker behind
``--set``, config.json and checkpoints is klane.config.fields'.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.resources
import importlib.util
import json
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from klane.config.fields import from_dict, parse_value, set_fields
from klane.config.model import (
    BACKBONES,
    ENCODERS,
    GFCMConfig,
    GFCTConfig,
    HeadConfig,
    ModelConfig,
    PillarEncoderConfig,
    ProjectorConfig,
    RNFConfig,
    RowRefHeadConfig,
    model_config,
    model_config_from_dict,
    network_names,
)
from klane.constants import HELDOUT, HELDOUT_FRACTION, MAX_DIST_TIMEOUT_S
from klane.errors import ConfigTypeError, InputError

__all__ = [
    "BACKBONES",
    "ENCODERS",
    "PRECISIONS",
    "TRAIN_PRECISIONS",
    "DataConfig",
    "EvalConfig",
    "ExperimentConfig",
    "GFCMConfig",
    "GFCTConfig",
    "HeadConfig",
    "ModelConfig",
    "PillarEncoderConfig",
    "ProjectorConfig",
    "RNFConfig",
    "RowRefHeadConfig",
    "TrainConfig",
    "apply_overrides",
    "check_field",
    "check_plugins",
    "config_from_dict",
    "load_preset",
    "model_config",
    "model_config_from_dict",
    "network_names",
    "parse_value",
    "preset_names",
    "set_fields",
]

PRESET_PACKAGE = "klane.presets"
PRECISIONS = ("fp32", "bf16", "fp16")  # numeric precision of a forward (klane.models.runtime)
TRAIN_PRECISIONS = ("auto", *PRECISIONS)  # "auto": bf16 on CUDA, fp32 elsewhere


def _check_choice(where: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise InputError(f"{where}={value!r}: expected one of {', '.join(allowed)}")


# Every size and range of a config, written once: checked when a config is made (a preset, --set, config.json, a
# checkpoint's config, dataclasses.replace) and by the commands for the options that set these keys (check_field
# with the option's name), before anything heavy is imported.
_AT_LEAST = {
    "train.epochs": 1,
    "train.batch_size": 1,
    "train.log_every": 1,
    "train.ckpt_every": 0,
    "train.val_every": 0,
    "train.threads": 0,
    "train.seed": 0,
    "data.workers": 0,
    "data.max_train_frames": 1,
    "data.max_val_frames": 1,
    "eval.batch_size": 1,
    "eval.warmup": 0,
}
_FINITE_AT_LEAST_0 = ("train.lr", "train.weight_decay", "train.min_lr", "train.grad_clip")
_FINITE_ABOVE_0 = ("train.dist_timeout_s",)


def field_problem(key: str, value: Any) -> str | None:
    """What is wrong with ``value`` for the config key ``key`` ("train.epochs", ...), or None (also for None, an
    unset optional size, and for keys without a range)."""
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return None  # unset, or not a number: set_fields / from_dict check the types
    if key in _AT_LEAST and not (float(value).is_integer() and value >= _AT_LEAST[key]):
        return f"expected an integer >= {_AT_LEAST[key]}"
    if key in _FINITE_AT_LEAST_0 and not (math.isfinite(value) and value >= 0):
        return "expected a finite number >= 0"
    if key in _FINITE_ABOVE_0 and not (math.isfinite(value) and 0 < value <= MAX_DIST_TIMEOUT_S):
        return f"expected a positive number of seconds, at most {MAX_DIST_TIMEOUT_S:.0e}"
    return None


def check_field(key: str, value: Any, option: str | None = None) -> None:
    """InputError (exit 2) when ``value`` is out of the range of config key ``key``; the message names ``option``
    (the command-line option that set it, e.g. "--max-frames") when given, else ``key=value``."""
    problem = field_problem(key, value)
    if problem is not None:
        raise InputError(f"{option} {value}: {problem}" if option else f"{key}={value!r}: {problem}")


def _check_section(section: str, obj: Any) -> None:
    for f in dataclasses.fields(obj):
        check_field(f"{section}.{f.name}", getattr(obj, f.name))


@dataclass(frozen=True)
class DataConfig:
    """Where the frames come from and how they are preprocessed.

    ``input`` is "auto" (the model's ``input_kind``), "proj" or "pillars". ``cache_dir`` holds exact preprocessed
    inputs ("" = the user cache folder, ``klane.data.dataset.default_cache_dir``; "none" = no cache). ``source``
    "klane" reads a K-Lane tree;
    ``"module:callable"`` builds a custom dataset ``callable(split, **source_args)`` (tests, plugins).
    ``compact_pillars`` drops empty pillars before batching (same eval outputs, much faster pillar encoder).
    ``sparse``: a K-Lane tree's inputs travel from the cache to the training device as they are stored (flat indices
    and values of the non-zeros, about 40x fewer bytes than the dense image) and are scattered into the dense input
    on the device (identical values). ``persistent_workers`` keeps the DataLoader workers between epochs;
    ``pin_memory`` pins batches for the host-to-device copy (CUDA only).
    ``val_split``: where validation (and so best.pt) is scored: "heldout" (default) is train frames held out of
    training, whole sequences (``heldout_fraction`` of them, at least one; a one-sequence tree: its last stretch of
    frames; ``klane.io.split.heldout_frames``), so nothing is picked on the test split; "test" is the published
    devkit's behaviour (best.pt picked on the reported test split, all train frames trained on).
    """

    data_root: str = ""
    cache_dir: str = ""
    workers: int = 2
    input: str = "auto"
    train_split: str = "train"
    val_split: str = HELDOUT
    heldout_fraction: float = HELDOUT_FRACTION
    max_train_frames: int | None = None
    max_val_frames: int | None = None
    source: str = "klane"
    source_args: dict = field(default_factory=dict)
    compact_pillars: bool = False
    sparse: bool = True
    persistent_workers: bool = True
    pin_memory: bool = True

    def __post_init__(self) -> None:
        _check_section("data", self)


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (paper defaults: Adam 2e-4, batch 4, 60 epochs, cosine over all iterations, seed 2021).

    ``precision``: "auto" (bf16 autocast on CUDA, fp32 elsewhere), "fp32", "bf16" or "fp16" (with a GradScaler),
    on any device when named. ``channels_last``: channels-last weights and image inputs on CUDA. ``tf32``: TF32
    matmuls and convolutions for the fp32 parts of training on CUDA (validation always runs ``eval.precision``
    without TF32). ``ckpt_every``: steps between mid-epoch last.pt writes (0: epoch ends only); ``ckpt_async``:
    write checkpoints in a background thread (a snapshot is taken at the step, the file appears atomically).
    ``dist_timeout_s``: the process group's collective timeout (DDP). ``tensorboard``: scalars into the run's tb/
    when the ``tensorboard`` package is installed (``pip install 'klane[tensorboard]'``; the start summary says
    whether it logs).
    """

    epochs: int = 60
    batch_size: int = 4
    lr: float = 2e-4
    weight_decay: float = 0.0
    min_lr: float = 0.0
    seed: int = 2021
    val_every: int = 1
    log_every: int = 20
    ckpt_every: int = 200
    precision: str = "auto"
    channels_last: bool = True
    tf32: bool = True
    cudnn_benchmark: bool = True
    device: str = "auto"
    threads: int = 0
    tensorboard: bool = True
    grad_clip: float = 0.0
    progress: bool = True
    ckpt_async: bool = True
    dist_timeout_s: float = 1800.0

    def __post_init__(self) -> None:
        _check_choice("train.precision", self.precision, TRAIN_PRECISIONS)
        _check_section("train", self)

    @staticmethod
    def upgrade_dict(data: Mapping[str, Any]) -> Mapping[str, Any]:
        """klane <= 0.2's ``amp`` (bf16 autocast on CUDA) as ``precision``: True -> "auto", False -> "fp32"."""
        if "amp" not in data:
            return data
        out = {k: v for k, v in data.items() if k != "amp"}
        out.setdefault("precision", "auto" if data["amp"] else "fp32")
        return out


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation and validation: split, batch size, whether to fuse the model, FPS warm-up iterations, precision.

    Training validation and ``klane eval`` run the same network (fused when ``fuse``) in the same ``precision``
    ("fp32" by default: the published evaluation's numbers; "bf16" changes decoded cells, see docs/gpu.md), so
    best.pt is picked by the number ``klane eval`` reports.
    """

    split: str = "test"
    batch_size: int = 1
    fuse: bool = True
    warmup: int = 3
    precision: str = "fp32"

    def __post_init__(self) -> None:
        _check_choice("eval.precision", self.precision, PRECISIONS)
        _check_section("eval", self)


@dataclass(frozen=True)
class ExperimentConfig:
    name: str = "experiment"
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def _preset_modules() -> dict[str, str]:
    """Preset name -> module name inside klane.presets (file ``proj28_gfc_t3.py`` is preset ``proj28-gfc-t3``)."""
    files = importlib.resources.files(PRESET_PACKAGE).iterdir()
    stems = [f.name[:-3] for f in files if f.name.endswith(".py") and not f.name.startswith("_")]
    return {stem.replace("_", "-"): f"{PRESET_PACKAGE}.{stem}" for stem in stems}


def preset_names() -> list[str]:
    """Names of the presets shipped in ``klane/presets/``."""
    return sorted(_preset_modules())


def load_preset(name_or_path: str | Path) -> ExperimentConfig:
    """Load a preset by name (``klane/presets/<name>.py``, hyphens written as underscores) or from a path to a
    ``.py`` file.

    Raises:
        FileNotFoundError: no such preset or file (the message lists the presets).
        TypeError: the file's ``config()`` does not return an ExperimentConfig.
    """
    text = str(name_or_path)
    path = Path(text)
    # A bare name is a preset even when a folder of that name sits in the working directory (e.g. ./demo/).
    if not (text.endswith(".py") or path.is_file()):
        presets = _preset_modules()
        if text not in presets:
            raise FileNotFoundError(
                f"unknown preset {text!r}; choose from {sorted(presets)} or give a path to a .py file"
            )
        return _config_of(importlib.import_module(presets[text]), f"preset {text!r}")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: preset file not found")
    spec = importlib.util.spec_from_file_location(f"klane_preset_{path.stem.replace('-', '_')}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return _config_of(module, str(path))


def _config_of(module, where: str) -> ExperimentConfig:
    if not hasattr(module, "config"):
        raise ConfigTypeError(f"{where}: a preset must define config() returning an ExperimentConfig")
    cfg = module.config()
    if not isinstance(cfg, ExperimentConfig):
        raise ConfigTypeError(f"{where}: config() returned {type(cfg).__name__}, expected ExperimentConfig")
    return cfg


def apply_overrides(cfg: ExperimentConfig, overrides: list[str] | tuple[str, ...]) -> ExperimentConfig:
    """Apply ``key=value`` strings (values parsed with ``ast.literal_eval``, type-checked against the field).

    Raises:
        InputError (a ValueError): an item is not ``key=value``, or a value a config refuses.
        ConfigKeyError (a KeyError): an unknown key (the message names it and lists the valid ones).
        ConfigTypeError (a TypeError): a value of the wrong type.
    """
    return set_fields(cfg, list(overrides), option="--set")


def config_from_dict(data: dict, where: str = "config") -> ExperimentConfig:
    """Rebuild an ExperimentConfig from ``to_dict()`` output (config.json, a checkpoint's ``config``; klane 0.1's
    model section ``{"name", "overrides"}`` is converted)."""
    return from_dict(ExperimentConfig, data, where)


def plugin_allowed(name: str, plugins: Collection[str]) -> bool:
    """Whether ``"module:callable"`` ``name`` is allowed by ``plugins`` (names given on the command line with
    ``--plugin``: a module allows each of its callables, a ``module:callable`` that one)."""
    return name in plugins or name.partition(":")[0] in plugins


def check_plugins(cfg: ExperimentConfig, plugins: Collection[str], where: str = "config") -> None:
    """Refuse a config that names out-of-tree code (``model.name`` or ``data.source`` of the form
    ``"module:callable"``) the caller did not allow: a name read from a checkpoint, a config.json or a run folder
    never imports a module by itself; only ``--plugin MODULE`` on the command line (``plugins``) allows it.

    Raises:
        InputError: the first such name, its key and the option that would allow it.
    """
    if isinstance(plugins, (str, bool)):
        raise TypeError(f"plugins: expected a collection of module names, not {plugins!r}")
    named = (
        ("model.name", cfg.model.name if cfg.model.is_plugin else None),
        ("data.source", cfg.data.source if cfg.data.source != "klane" else None),
    )
    for key, name in named:
        if name is not None and not plugin_allowed(name, plugins):
            module = name.partition(":")[0]
            raise InputError(
                f"{where}: {key} {name!r} is out-of-tree code (it would import module {module!r}); "
                f"klane imports it only when the command line names it: --plugin {module}"
            )
