"""Filling the input cache ahead of training (``klane cache``), in shards: N hosts or N array-job tasks fill one
shared cache folder at once, each its own frames (``--shard I/N``), every entry written to a temp file and renamed
into place (klane.data.cache), so concurrent writers never corrupt an entry and a reader sees whole entries only.
A shard killed mid-way is rerun alone: what it wrote is kept (entries whose checksum and source stamp match), its
temp files are removed, the rest is built. A trainer given the folder (``--cache-dir``) then reads every frame
from it without parsing a cloud."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from klane.atomic import TEMP_NAME
from klane.data.cache import InputCache
from klane.data.dataset import input_source, load_inputs
from klane.io import DatasetIndex
from klane.workers import run_tasks, shard_items

_TEMP_TARGET = re.compile(r"^\.(.+)\.[a-z0-9_]{8}\.tmp$")


@dataclass(frozen=True)
class CacheFill:
    frames: int  # labelled frames of the splits, all shards
    shard: int  # frames of this shard
    built: int
    kept: int
    temps_removed: int


def cache_frames(data_root: str | os.PathLike, splits: tuple[str, ...] = ("train", "test")) -> list:
    """The labelled frames a trainer reads from the cache, in one order every host agrees on (by ts)."""
    index = DatasetIndex(data_root)
    records = {r.ts: r for split in splits for r in index.split(split) if r.has("label")}
    return [records[ts] for ts in sorted(records)]


def fill_cache(
    data_root: str | os.PathLike,
    cache_dir: str | os.PathLike,
    kind: str = "proj",
    splits: tuple[str, ...] = ("train", "test"),
    shard: tuple[int, int] = (0, 1),
    workers: int = 1,
    progress: bool = False,
) -> CacheFill:
    """Build the ``kind`` cache entries of shard ``shard`` of ``cache_frames`` in ``cache_dir`` (kept where valid)."""
    frames = cache_frames(data_root, splits)
    mine = shard_items(frames, shard)
    cache = InputCache(cache_dir)
    names = {cache.path(r.ts, kind).name for r in mine}
    removed = 0
    for entry in os.scandir(cache_dir):  # temps of this shard's entries only: another shard may be writing its own
        match = _TEMP_TARGET.match(entry.name)
        if TEMP_NAME.match(entry.name) and match and match.group(1) in names and entry.is_file(follow_symlinks=False):
            try:
                os.unlink(entry.path)
                removed += 1
            except OSError:
                pass
    tasks = [(r, kind, str(cache_dir)) for r in mine]
    built = sum(
        run_tasks(_fill_one, tasks, workers=workers, progress=progress, desc=f"klane cache {shard[0]}/{shard[1]}")
    )
    return CacheFill(len(frames), len(mine), built, len(mine) - built, removed)


def _fill_one(task: tuple) -> int:
    """1 when the entry was built, 0 when a valid one was there."""
    record, kind, cache_dir = task
    cache = InputCache(Path(cache_dir))
    if cache.get(record.ts, kind, input_source(record, kind), sparse=True) is not None:
        return 0
    load_inputs(record, kind, cache, sparse=True)
    return 1
