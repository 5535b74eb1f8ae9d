"""torch Dataset over a K-Lane tree (klane.io.DatasetIndex) producing network inputs and labels."""

from __future__ import annotations

import hashlib
import importlib
import logging
import os
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from klane import constants as C
from klane.config import plugin_allowed
from klane.constants import HELDOUT, HELDOUT_FRACTION
from klane.data.arena import BatchArena
from klane.data.cache import InputCache
from klane.data.sparse import collate_sparse, item_entries, pack, sparse_names
from klane.errors import InputError
from klane.geometry.bev import pillarize, project
from klane.io import DatasetIndex, read_label, read_pcd, read_pillars
from klane.io.split import heldout_frames
from klane.outputs import probe_writable

log = logging.getLogger(__name__)

INPUT_KINDS = ("proj", "pillars")
PROJ_FIELDS = C.PCD_FIELDS  # klane.bev.project: x, y, z, intensity, reflectivity
PILLAR_FIELDS = ("x", "y", "z", "intensity")  # klane.bev.pillarize


def input_source(record, kind: str) -> Path:
    """The file a frame's ``kind`` input is made from: its bev_tensor pickle (pillars, when present) or its cloud."""
    if kind not in INPUT_KINDS:
        raise ValueError(f"input kind {kind!r}; expected one of {INPUT_KINDS}")
    if kind == "pillars" and record.has("bev_tensor"):
        return record.paths["bev_tensor"]
    if record.has("pc"):
        return record.paths["pc"]
    raise FileNotFoundError(f"frame {record.ts} ({record.seq}): no point cloud (pc/pc_<ts>.pcd) to build {kind}")


def load_inputs(record, kind: str, cache: InputCache | None = None, sparse: bool = False) -> dict[str, np.ndarray]:
    """The network input of one frame.

    Args:
        record: a ``klane.io.FrameRecord``.
        kind: "proj" -> ``{"proj": (3, 1152, 1152) float32}`` (klane.bev.project of the cloud);
            "pillars" -> ``{"pillars": (20736, 32, 7) float32, "pillar_indices": (20736, 3) int32}`` from the
            frame's bev_tensor pickle when present, else klane.bev.pillarize of the cloud.
        cache: optional exact cache of preprocessed inputs.
        sparse: each array as klane.data.sparse pieces (``proj.index``, ``proj.values``, ``proj.shape``), as the
            cache stores them: what the training loader moves (``collate`` batches them, ``model_inputs`` makes
            them dense on the device).
    """
    source = input_source(record, kind)
    if cache is not None:
        hit = cache.get(record.ts, kind, source, sparse=sparse)
        if hit is not None:
            return hit
    # read only the fields the input needs: a cloud without one is refused by the reader, naming the file
    if kind == "proj":
        arrays = {"proj": np.asarray(project(read_pcd(source, fields=PROJ_FIELDS)), dtype=np.float32)}
    elif source == record.paths.get("bev_tensor"):
        pillars, indices = read_pillars(source)
        arrays = {"pillars": np.asarray(pillars, np.float32), "pillar_indices": np.asarray(indices, np.int32)}
    else:
        pillars, indices = pillarize(read_pcd(source, fields=PILLAR_FIELDS))
        arrays = {"pillars": np.asarray(pillars, np.float32), "pillar_indices": np.asarray(indices, np.int32)}
    if not sparse:
        if cache is not None:
            cache.put(record.ts, kind, source, arrays)
        return arrays
    pieces = {name: pack(array) for name, array in arrays.items()}
    if cache is not None:
        cache.put_pieces(record.ts, kind, source, pieces)
    return {k: v for name, parts in pieces.items() for k, v in item_entries(name, parts).items()}


class LaneDataset(Dataset):
    """Labelled frames of one split of a K-Lane tree.

    Each item: the input arrays of :func:`load_inputs` (as sparse pieces when ``sparse``, except compacted
    pillars, which are small already), ``label`` (144, 150) uint8 and ``index`` (int).
    """

    def __init__(
        self,
        data_root: str | os.PathLike,
        split: str,
        kind: str,
        cache_dir: str | os.PathLike | None = None,
        max_frames: int | None = None,
        compact_pillars: bool = False,
        sparse: bool = False,
        heldout: str = "",
        heldout_fraction: float = HELDOUT_FRACTION,
    ):
        if kind not in INPUT_KINDS:
            raise ValueError(f"input kind {kind!r}; expected one of {INPUT_KINDS}")
        self.index = DatasetIndex(data_root)
        if split == HELDOUT:  # the validation frames held out of the train split (klane.io.split.heldout_frames)
            split, heldout = "train", "keep"
        self.records = [r for r in self.index.split(split) if r.has("label")]
        if heldout:  # "keep": only the held-out frames; "drop": the train split without them
            held = heldout_frames(self.records, heldout_fraction)
            self.records = [r for r in self.records if (r.ts in held) == (heldout == "keep")]
            split = HELDOUT if heldout == "keep" else split
        if not self.records:
            raise FileNotFoundError(f"{data_root}: no labelled frames in split {split!r}")
        if max_frames is not None:
            self.records = self.records[:max_frames]
        self.kind = kind
        self.cache = InputCache(cache_dir) if cache_dir else None
        self.compact_pillars = compact_pillars
        self.sparse = sparse and not (compact_pillars and kind == "pillars")

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> dict[str, Any]:
        record = self.records[i]
        item = load_inputs(record, self.kind, self.cache, sparse=self.sparse)
        if self.compact_pillars and self.kind == "pillars":
            item = compact_pillars(item)
        item["label"] = np.asarray(read_label(record.paths["label"]), dtype=np.uint8)
        item["index"] = i
        return item


def compact_pillars(item: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Drop the empty (all-zero) pillars of a K-Lane pillar tensor: (P', 32, 7) and (P', 3), P' = filled pillars.

    The pillar encoder masks empty pillars out of its canvas, so in eval mode the output is identical to the full
    (20736, 32, 7) tensor's; in training only the BatchNorm batch statistics differ (fewer zero rows). About 6x
    less encoder work on typical frames.
    """
    pillars, indices = item["pillars"], item["pillar_indices"]
    keep = np.abs(pillars).reshape(len(pillars), -1).max(axis=1) > 0
    if not keep.any():
        keep[0] = True  # keep one (empty) pillar so shapes stay valid
    return {
        **item,
        "pillars": np.ascontiguousarray(pillars[keep]),
        "pillar_indices": np.ascontiguousarray(indices[keep]),
    }


def _import_callable(spec: str):
    module_name, _, attr = spec.partition(":")
    if not attr:
        raise ValueError(f"{spec!r}: expected 'module:callable'")
    return getattr(importlib.import_module(module_name), attr)


def default_cache_dir(data_root: str | os.PathLike) -> Path:
    """The user cache folder of a data root's preprocessed inputs: ``$XDG_CACHE_HOME/klane/inputs/<name>-<key>``
    (``~/.cache`` without XDG_CACHE_HOME), keyed by the root's absolute path, so a read-only dataset trains and two
    trees never share entries (entries also record their source file's size and mtime)."""
    root = Path(data_root).absolute()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    key = hashlib.sha256(str(root).encode("utf-8")).hexdigest()[:12]
    return base / "klane" / "inputs" / f"{root.name or 'root'}-{key}"


def resolve_cache_dir(data_root: str, cache_dir: str) -> str | None:
    """``data.cache_dir``: "none" -> no cache; a folder -> that folder (it must be writable); "" -> the user cache
    folder of ``data_root`` (``default_cache_dir``), or no cache with a warning when that cannot be written."""
    if cache_dir.lower() == "none":
        return None
    if cache_dir:
        probe_writable(cache_dir, "data.cache_dir (--cache-dir)")
        return cache_dir
    if not data_root:
        return None
    folder = default_cache_dir(data_root)
    try:
        probe_writable(folder, "the input cache")
    except InputError as exc:
        log.warning("no input cache (%s); pass --cache-dir DIR to keep one", exc)
        return None
    return str(folder)


def build_dataset(
    data_cfg, split: str, kind: str, max_frames: int | None = None, plugins: Collection[str] = ()
) -> Dataset:
    """The dataset a DataConfig describes (a K-Lane tree, or a ``module:callable`` source whose module
    ``plugins`` names: ``klane train --plugin``; a config's name alone never imports anything)."""
    if data_cfg.source != "klane":
        if isinstance(plugins, (str, bool)) or not plugin_allowed(data_cfg.source, plugins):
            raise InputError(
                f"data.source {data_cfg.source!r} is out-of-tree code; klane imports it only when the "
                f"command line names it: --plugin {data_cfg.source.partition(':')[0]}"
            )
        return _import_callable(data_cfg.source)(split=split, kind=kind, **data_cfg.source_args)
    if not data_cfg.data_root:
        raise ValueError("no data root: pass --data-root ROOT (or --set data.data_root=ROOT)")
    root = Path(data_cfg.data_root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: data root is not a folder")
    heldout = "drop" if split == data_cfg.train_split == "train" and data_cfg.val_split == HELDOUT else ""
    return LaneDataset(
        root,
        split,
        kind,
        resolve_cache_dir(data_cfg.data_root, data_cfg.cache_dir),
        max_frames,
        compact_pillars=data_cfg.compact_pillars,
        sparse=data_cfg.sparse,
        heldout=heldout,
        heldout_fraction=data_cfg.heldout_fraction,
    )


def collate(items: Sequence[dict[str, Any]]) -> dict[str, torch.Tensor]:
    """Stack items into the batch dict: ``proj`` (B, 3, 1152, 1152) or ``pillars`` (B, 20736, 32, 7) float32 and
    ``pillar_indices`` (B, 20736, 3) int64, ``label`` (B, 144, 150) uint8, ``index`` (B,) int64.
    Compacted pillar tensors of different lengths are padded with empty pillars to the longest. Sparse inputs
    (klane.data.sparse pieces) stay sparse: their pieces are concatenated (``collate_sparse``). Every tensor is a
    view of one buffer (klane.data.arena: one shared-memory segment per batch through the loader's hand-off)."""
    arena = BatchArena()
    batch: dict[str, Any] = {}
    sparse = sparse_names(items[0])
    for name in sparse:
        batch.update(collate_sparse(items, name, arena))
    pieces = {f"{name}.{p}" for name in sparse for p in ("index", "values", "shape")}
    for key in items[0]:
        if key in pieces:
            continue
        values = [item[key] for item in items]
        if key == "index":
            arena.add(key, np.int64, (len(values),), lambda out, v=values: out.__setitem__(slice(None), v))
            continue
        values = [np.asarray(v) for v in values]
        longest = max(len(v) for v in values) if values[0].ndim else 0
        shape = (len(values), longest, *values[0].shape[1:]) if values[0].ndim else (len(values),)
        dtype = np.int64 if key == "pillar_indices" else values[0].dtype
        arena.add(key, dtype, shape, lambda out, v=values: _stack(v, out))
    batch.update(arena.build())
    return batch


def _stack(values: list[np.ndarray], out: np.ndarray) -> None:
    """``values`` stacked into ``out``; shorter ones (compacted pillars) padded with zeros (empty pillars)."""
    if out.ndim > 1 and any(len(v) != out.shape[1] for v in values):
        out[...] = 0
        for b, v in enumerate(values):
            out[b, : len(v)] = v
    else:
        np.stack(values, out=out)
