"""What the API works on: the data root, its dataset index, the model list, one write lock, caches."""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from collections import OrderedDict, deque
from pathlib import Path
from typing import Annotated

from fastapi import Depends, Request

import klane.io
from klane import constants as C
from klane.app.models import ModelCatalog
from klane.app.safety import AppError, check_inside, relative_name
from klane.app.saving import TreeWriteLock

DESCRIPTION_FILE = klane.io.TEST_DESCRIPTIONS
PREFETCH_WAIT_S = 0.2  # the longest the prefetcher waits for the requests being served

log = logging.getLogger(__name__)


class Lru:
    """A small thread-safe LRU cache."""

    def __init__(self, size: int):
        self.size = size
        self._data: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key):
        with self._lock:
            if key in self._data:
                self._data.move_to_end(key)
                return self._data[key]
        return None

    def put(self, key, value) -> None:
        with self._lock:
            self._data[key] = value
            self._data.move_to_end(key)
            while len(self._data) > self.size:
                self._data.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._data.clear()


class AppState:
    """What the API works on: the data root, its index, the optional predictor, one write lock, caches."""

    def __init__(self, data_root: str | os.PathLike, models: ModelCatalog | None = None):
        root = Path(data_root)
        if not root.is_dir():
            raise FileNotFoundError(f"{root}: data root not found (expected a K-Lane tree with train/ and test/)")
        self.root = root.absolute()
        self.root_real = Path(os.path.realpath(root))
        self.index = klane.io.DatasetIndex(self.root)
        self.problems: list[str] = []
        self.frames: list = self._confined(list(self.index.frames))
        self._by_ts: dict = {rec.ts: rec for rec in self.frames}
        self._pos: dict[str, int] = {rec.ts: i for i, rec in enumerate(self.frames)}
        self.models = models if models is not None else ModelCatalog()
        self.score_job = None
        self.write_lock = TreeWriteLock(self.root)  # across threads and every klane app on this tree
        self.bev_cache = Lru(16)
        self.points_cache = Lru(3)
        self.cloud_cache = Lru(4)  # parsed clouds, shared by the BEV view and the 3D points of a frame
        self._parse_locks: dict = {}
        self._parse_locks_lock = threading.Lock()
        self.pred_cache = Lru(64)
        self.desc_cache = Lru(256)
        self.edit_cache = Lru(64)
        self._prefetch: deque = deque()
        self._prefetch_lock = threading.Lock()
        self._prefetching = False
        self._in_flight = 0  # HTTP requests being served (server.py counts them): the prefetcher lets them go first

    def _confined(self, frames: list) -> list:
        """The index's frames, without the conditions of a description_frames_test.txt that resolves outside the
        data root (the index reads it wherever it points; the app shows nothing from outside)."""
        try:
            check_inside(self.root_real, self.description_path(), self.root)
        except AppError as exc:
            log.warning("%s", exc.message)
            self.problems.append(exc.message)
            return [dataclasses.replace(rec, conditions=(), num_lanes=None) for rec in frames]
        return frames

    def prefetch(self, fn, recs) -> None:
        """Run ``fn(self, rec)`` for each record in a background thread (warming a cache before the page asks);
        failures are left for the real request to report. The thread ends when it runs out of work."""
        with self._prefetch_lock:
            self._prefetch.extend((fn, rec) for rec in recs)
            if self._prefetch and not self._prefetching:
                self._prefetching = True
                threading.Thread(target=self._prefetcher, daemon=True, name="klane-prefetch").start()

    def parse_lock(self, key) -> threading.Lock:
        """One lock per file being parsed: the second of two requests for one cloud waits for the first's parse
        instead of parsing it again (two parses of one ASCII cloud only queue on the GIL)."""
        with self._parse_locks_lock:
            if len(self._parse_locks) > 64:
                self._parse_locks = {k: v for k, v in self._parse_locks.items() if v.locked()}
            return self._parse_locks.setdefault(key, threading.Lock())

    def request_started(self) -> None:
        with self._prefetch_lock:
            self._in_flight += 1

    def request_ended(self) -> None:
        with self._prefetch_lock:
            self._in_flight -= 1

    def _wait_for_requests(self, most_s: float = PREFETCH_WAIT_S) -> None:
        """Let the requests being served finish first (the page's own requests share the interpreter with the
        prefetch), but never wait longer than ``most_s``."""
        deadline = time.monotonic() + most_s
        while self._in_flight > 0 and time.monotonic() < deadline:
            time.sleep(0.005)

    def _prefetcher(self) -> None:
        while True:
            self._wait_for_requests()
            with self._prefetch_lock:
                if not self._prefetch:
                    self._prefetching = False
                    return
                fn, rec = self._prefetch.popleft()
            try:
                fn(self, rec)
            except (AppError, OSError, ValueError):
                pass

    @property
    def predictor(self):
        """The active model's predictor (None when no model is active)."""
        return self.models.predictor

    # -- lookups -------------------------------------------------------------------------------------------
    def record(self, ts: str):
        rec = self._by_ts.get(ts)
        if rec is None:
            raise AppError(404, f"frame {ts!r} is not in the dataset index of {self.root}")
        return rec

    def split_frames(self, split: str) -> list:
        return [rec for rec in self.frames if rec.split == split]

    def sequence(self, seq: str) -> str:
        if seq not in self.index.sequences:
            raise AppError(404, f"sequence {seq!r} not found; the tree has {len(self.index.sequences)} sequences")
        return seq

    def frame_file(self, rec, kind: str) -> Path:
        if not rec.has(kind):
            raise AppError(404, f"frame {rec.ts} ({rec.seq}): no {kind} file")
        return check_inside(self.root_real, rec.paths[kind], self.root)

    def write_paths(self, rec) -> dict:
        split = rec.split if rec.split in C.LABELLED_SPLITS else "train"
        return klane.io.frame_paths(self.root, rec.seq, rec.ts, split)

    def calib_path(self, seq: str) -> Path:
        return klane.io.sequence_paths(self.root, seq).calib

    def description_path(self) -> Path:
        return self.root / DESCRIPTION_FILE

    def rel(self, path: Path) -> str:
        return relative_name(self.root, path)

    def neighbours(self, rec, span: int = 1) -> list:
        """The frames next to ``rec`` in the index order (the ones the page shows next)."""
        pos = self._pos[rec.ts]
        return [self.frames[i] for i in range(pos - span, pos + span + 1) if i != pos and 0 <= i < len(self.frames)]

    def replace_record(self, new) -> None:
        """Put the record of a frame that a save changed into the index (copies swapped in: readers never see a
        half-updated list; saves hold the write lock). Re-listing 15k frames would take a second or two."""
        frames = list(self.frames)
        frames[self._pos[new.ts]] = new
        by_ts = dict(self._by_ts)
        by_ts[new.ts] = new
        self.frames, self._by_ts = frames, by_ts


def app_state(request: Request) -> AppState:
    """The AppState of the app serving ``request`` (a FastAPI dependency)."""
    return request.app.state.klane


StateDep = Annotated[AppState, Depends(app_state)]
