"""klane checkpoints, the one place torch files are read and written.

A checkpoint is a torch.save dict ``{"format": "klane-ckpt-1", "model": state_dict, "config": {..., "model":
ModelConfig as a dict}, "epoch": int, ...}`` (a training run adds optimiser, scheduler and RNG states, all tensors
and plain data), written atomically. Every file is read with ``torch.load(weights_only=True)``: tensors, numbers,
strings, lists, tuples and dicts only, so a file cannot run code; one that needs anything else is refused with a
one-line CheckpointError naming it. klane 0.1 training checkpoints (numpy RNG states) load through a short
allow-list of numpy's array types. Weights exported as ``.safetensors`` (``export_safetensors``) load here too.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import pickle
import zipfile
from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy._core.multiarray import _reconstruct
from torch import nn

from klane.atomic import atomic_write_bytes
from klane.config.model import ModelConfig, model_config_from_dict
from klane.errors import CheckpointError
from klane.models.build import build

CKPT_FORMAT = "klane-ckpt-1"
WEIGHTS_FORMAT = "klane-weights-1"  # safetensors metadata "format"

# What klane 0.1 pickled besides tensors: np.random.get_state() (a uint32 array) in training checkpoints. Array
# reconstruction builds data, it calls nothing else; any other global still makes the load fail.
_NUMPY_ARRAYS = [
    _reconstruct,
    (_reconstruct, "numpy.core.multiarray._reconstruct"),  # the name numpy 1.x pickled
    np.ndarray,
    np.dtype,
    np.dtypes.UInt32DType,
]


# A torch.save zip stores its members uncompressed; one that declares much more than the file holds (a deflated
# member of zeros) would be inflated by torch.load before anything could be checked (docs/robustness.md).
MAX_INFLATE_RATIO = 4
MAX_INFLATE_SLACK = 1 << 20


def check_zip_sizes(path: Path, what: str = "checkpoint") -> None:
    """Refuse a zip file whose members declare more than 4x the file's size + 1 MiB (read from the zip's
    directory, nothing inflated). Not a zip: nothing to check. CheckpointError naming the file."""
    size = path.stat().st_size
    try:
        if not zipfile.is_zipfile(path):
            return
        with zipfile.ZipFile(path) as zf:
            declared = sum(info.file_size for info in zf.infolist())
    except (OSError, zipfile.BadZipFile, ValueError) as exc:
        raise CheckpointError(f"{path}: not a readable torch {what} ({_first_line(exc)})") from None
    limit = MAX_INFLATE_RATIO * size + MAX_INFLATE_SLACK
    if declared > limit:
        raise CheckpointError(
            f"{path}: refused: its zip members declare {declared:,} bytes, more than 4x the "
            f"file's {size:,} bytes + 1 MiB ({limit:,}); a torch {what} stores its data "
            f"uncompressed"
        )


def _unsafe_globals(path: Path) -> list[str]:
    try:
        return list(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception:  # noqa: BLE001 - only to name the culprit in the message
        return []


def load_torch_file(path: str | os.PathLike) -> Any:
    """``torch.load(path, weights_only=True)`` with one-line errors naming the file.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError (a ValueError): empty, truncated or not a torch file, or a file that needs code to load.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: empty file, expected a torch checkpoint (.pt/.pth)")
    check_zip_sizes(path)
    with open(path, "rb") as f:
        head = f.read(4)
    if not (head.startswith(b"PK\x03\x04") or head[:1] == b"\x80"):  # torch's zip form, or its legacy pickle
        raise CheckpointError(
            f"{path}: not a torch checkpoint (neither torch's zip form nor a pickle); expected .pt/.pth"
        )
    try:
        with torch.serialization.safe_globals(_NUMPY_ARRAYS):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        unsafe = _unsafe_globals(path)
        if unsafe or "Unsupported global" in str(exc) or "weights_only" in str(exc):
            what = ", ".join(unsafe) if unsafe else str(exc).strip().splitlines()[0][:160]
            raise CheckpointError(
                f"{path}: refused: loading it would call {what}; a klane or published checkpoint "
                f"holds only tensors and plain data"
            ) from None
        raise CheckpointError(f"{path}: not a readable torch checkpoint ({_first_line(exc)})") from None
    except (
        RuntimeError,
        EOFError,
        OSError,
        ValueError,
        zipfile.BadZipFile,
        KeyError,
        AttributeError,
        IndexError,
        TypeError,
    ) as exc:  # what torch raises on truncated or foreign bytes
        raise CheckpointError(f"{path}: not a readable torch checkpoint ({_first_line(exc)})") from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:160]}" if text else type(exc).__name__


def write_checkpoint(path: str | os.PathLike, ckpt: dict[str, Any], overwrite: bool = False) -> Path:
    """torch.save ``ckpt`` to ``path`` through a temp file + rename (a half-written file never has the name)."""
    buffer = io.BytesIO()
    torch.save(ckpt, buffer)
    return atomic_write_bytes(path, buffer.getvalue(), overwrite=overwrite)


def model_config_dict(model: nn.Module) -> dict[str, Any]:
    """The ``config["model"]`` entry of a network built by klane.models.build (its ModelConfig as a dict)."""
    cfg = getattr(getattr(model, "module", model), "config", None)
    if not isinstance(cfg, ModelConfig):
        raise CheckpointError(f"{type(model).__name__} has no ModelConfig (.config) to record; pass config={{...}}")
    return dataclasses.asdict(cfg)


def save_checkpoint(
    path: str | os.PathLike,
    model: nn.Module,
    config: dict | None = None,
    epoch: int = 0,
    overwrite: bool = False,
    **extra,
) -> Path:
    """Write ``model``'s weights with ``config`` and ``epoch`` (plus ``extra`` entries, e.g. optimizer state).

    ``config["model"]`` defaults to the model's ModelConfig. Atomic; FileExistsError if ``path`` exists and
    ``overwrite`` is False.
    """
    module = getattr(model, "module", model)  # unwrap DistributedDataParallel
    config = dict(config or {})
    config.setdefault("model", model_config_dict(module))
    ckpt = {"format": CKPT_FORMAT, "model": module.state_dict(), "config": config, "epoch": int(epoch), **extra}
    return write_checkpoint(path, ckpt, overwrite=overwrite)


def zoo_file(path_or_name: str | os.PathLike) -> str | os.PathLike:
    """A zoo model's file for its name (klane.models.zoo) when no file of that name exists; else the path as given."""
    from klane.models.zoo import resolve_checkpoint, zoo_names

    if str(path_or_name) in zoo_names() and not Path(path_or_name).exists():
        return resolve_checkpoint(path_or_name)
    return path_or_name


def read_checkpoint(path_or_dict: str | os.PathLike | dict) -> dict[str, Any]:
    """The checkpoint dict (safely loaded, validated; CheckpointError naming the file when it is not klane's).

    A name of klane's model zoo (``"sim-drives"``) loads the shipped file when no file of that name exists."""
    where = "checkpoint"
    if isinstance(path_or_dict, (str, os.PathLike)):
        path_or_dict = zoo_file(path_or_dict)
        where = str(path_or_dict)
        if str(path_or_dict).endswith(".safetensors"):
            return _read_safetensors(Path(path_or_dict))
        ckpt = load_torch_file(path_or_dict)
    else:
        ckpt = path_or_dict
    if not isinstance(ckpt, dict) or ckpt.get("format") != CKPT_FORMAT:
        found = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        hint = " (a published K-Lane checkpoint? use `klane convert-official`)" if isinstance(ckpt, dict) else ""
        raise CheckpointError(f"{where}: not a klane checkpoint: format {found!r}, expected {CKPT_FORMAT!r}{hint}")
    config = ckpt.get("config")
    model_cfg = config.get("model") if isinstance(config, dict) else None
    if not isinstance(model_cfg, dict) or "name" not in model_cfg or not isinstance(ckpt.get("model"), dict):
        raise CheckpointError(f"{where}: checkpoint lacks 'model' weights or config['model']['name']")
    return ckpt


def pack_checkpoint(src: str | os.PathLike, dest: str | os.PathLike, overwrite: bool = False) -> Path:
    """A training checkpoint (best.pt) as a zoo file: its weights, config and epoch only (no optimiser state), the
    input cache folder dropped. How klane.models.zoo's ``sim-drives.pt`` was made from ``runs/sim-drives/best.pt``."""
    ckpt = read_checkpoint(src)
    config = dict(ckpt["config"])
    if isinstance(config.get("data"), dict):
        config["data"] = {**config["data"], "cache_dir": ""}  # a folder of the machine that trained it
    packed = {"format": CKPT_FORMAT, "model": ckpt["model"], "config": config, "epoch": int(ckpt.get("epoch", 0))}
    return write_checkpoint(dest, packed, overwrite=overwrite)


def load_checkpoint(
    path_or_dict: str | os.PathLike | dict,
    map_location: str | torch.device | None = "cpu",
    plugins: Collection[str] = (),
) -> tuple[nn.Module, dict]:
    """(network with the checkpoint's weights, the checkpoint dict), loaded strictly.

    The network is built from ``config["model"]`` (this version's ModelConfig, or klane 0.1's ``{"name",
    "overrides"}``). ``plugins``: the modules a ``"module:callable"`` network may be imported from, as the command line
    named them (``klane.models.build``); a checkpoint's name alone never imports anything.
    """
    ckpt = read_checkpoint(path_or_dict)
    where = str(path_or_dict) if isinstance(path_or_dict, (str, os.PathLike)) else "checkpoint"
    cfg = model_config_from_dict(ckpt["config"]["model"], where=f"{where}: config['model']")
    with torch.device("meta"):  # every tensor comes from the checkpoint (strict), so skip the random init
        model = build(cfg, plugins=plugins)
    state = ckpt["model"]
    for prefix in ("module.", "_orig_mod."):  # DistributedDataParallel, torch.compile wrappers
        state = {k.removeprefix(prefix): v for k, v in state.items()}
    try:
        model.load_state_dict(state, strict=True, assign=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{where}: weights do not fit {cfg.name} ({_first_line(exc)})") from None
    if map_location is not None:
        model.to(map_location)
    return model, ckpt


def export_safetensors(path: str | os.PathLike, model: nn.Module, overwrite: bool = False) -> Path:
    """Write ``model``'s weights as safetensors (no pickle at all), its ModelConfig in the metadata, so
    ``load_checkpoint`` and any safetensors reader can load it. Atomic."""
    from safetensors.torch import save

    tensors = {k: v.detach().contiguous().cpu() for k, v in getattr(model, "module", model).state_dict().items()}
    meta = {"format": WEIGHTS_FORMAT, "model": json.dumps(model_config_dict(model), sort_keys=True)}
    return atomic_write_bytes(path, save(tensors, metadata=meta), overwrite=overwrite)


def _read_safetensors(path: Path) -> dict[str, Any]:
    from safetensors import SafetensorError
    from safetensors.torch import load

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    data = path.read_bytes()
    try:
        tensors = load(data)
        meta = json.loads(data[8 : 8 + int.from_bytes(data[:8], "little")]).get("__metadata__") or {}
        model_cfg = json.loads(meta["model"])
    except (SafetensorError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path}: not a klane safetensors file ({_first_line(exc)})") from None
    if meta.get("format") != WEIGHTS_FORMAT:
        raise CheckpointError(f"{path}: safetensors format {meta.get('format')!r}, expected {WEIGHTS_FORMAT!r}")
    return {"format": CKPT_FORMAT, "model": tensors, "config": {"model": model_cfg}, "epoch": 0}
