"""Where an import writes: a new sequence of a K-Lane tree, built aside and moved into place complete.

The sequence is written under ``OUT/.klane-import-seq_N/train/seq_N/`` (a hidden folder the index ignores) and
renamed to ``OUT/train/seq_N/`` after its last file, so a tree never shows half a sequence. The tree's manifest
(klane-manifest.json) says "incomplete" from the start until then, so a killed import is visible to
``klane check``; an import that fails with an error is rolled back: its folder is removed, the manifest restored
and a folder it created removed again, so OUT is left as it was.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import klane
from klane import io as kio
from klane.bag.cloud import Cloud
from klane.geometry import bev
from klane.io.index import SEQ_PATTERN
from klane.io.pcd import encode_ascii_pcd, encode_pcd
from klane.io.sensor import SensorSpec, write_sensor

log = logging.getLogger(__name__)

WRITER = f"klane import-bag {klane.__version__}"


def target_sequence(out: Path, seq: int | None, append: bool) -> tuple[str, bool]:
    """The sequence to create in ``out`` and whether ``out`` is a new tree; refuses anything that would overwrite.

    Raises:
        FileExistsError: ``out`` is not empty and ``append`` is False, or the sequence exists.
        ValueError: ``append`` into a folder that is not a K-Lane tree, or ``out`` cannot be written.
    """
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out}: exists and is not a folder")
    nonempty = out.is_dir() and any(out.iterdir())
    if nonempty and not append:
        raise FileExistsError(f"{out}: folder is not empty; pass --append to add the bag as a new sequence")
    numbers = []
    if nonempty:
        if not (out / "train").is_dir():
            raise ValueError(f"{out}: not a K-Lane tree (no train/ folder); --append adds a sequence to a tree")
        numbers = [int(m.group(1)) for p in (out / "train").iterdir() if (m := SEQ_PATTERN.match(p.name))]
    number = seq if seq is not None else max(numbers, default=0) + 1
    if number < 1:
        raise ValueError(f"--seq {number}: expected a sequence number >= 1")
    name = f"seq_{number}"
    if (out / "train" / name).exists():
        raise FileExistsError(f"{out / 'train' / name}: already exists; choose another --seq (never overwritten)")
    parent = next(p for p in (out, *out.parents) if p.exists())
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{out}: cannot write under {parent} (permission denied)")
    return name, not nonempty


def existing_time_strings(out: Path) -> set[str]:
    """Time strings of the frames already in the tree (a new frame must not repeat one)."""
    if not (out / "train").is_dir():
        return set()
    return {f.ts for f in kio.DatasetIndex(out, strict=False).frames}


class SequenceWriter:
    """Writes the frames of one new sequence; :meth:`commit` moves it into the tree, :meth:`rollback` undoes."""

    def __init__(self, out: Path, seq: str, pcd_format: str = "ascii"):
        self.out, self.seq, self.pcd_format = out, seq, pcd_format
        self.previous = kio.read_manifest(out) if out.is_dir() else None
        self.created = [p for p in (out, out / "test") if not p.exists()]  # folders to remove again on rollback
        self.had_manifest = (out / kio.MANIFEST_NAME).exists()
        self.staging = out / f".klane-import-{seq}"
        self.seq_dir = self.staging / "train" / seq
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="klane-import-writer")
        self._pending: Future | None = None
        self._pending_ts: str | None = None

    def begin(self, conditions: Iterable[str]) -> None:
        """Create the folders, mark the tree incomplete and write description.txt (proves OUT is writable)."""
        if self.staging.exists():
            log.warning("removing %s, left by an interrupted import", self.staging)
            shutil.rmtree(self.staging)
        (self.out / "test").mkdir(parents=True, exist_ok=True)
        self.manifest = kio.start_manifest(self.out, WRITER)
        kio.make_sequence_dirs(self.staging, self.seq)
        kio.write_description(self.seq_dir / "description.txt", list(conditions))

    def has(self, ts: str) -> bool:
        """Whether frame ``ts`` was written already (or is being written)."""
        return ts == self._pending_ts or kio.frame_paths(self.staging, self.seq, ts, "unlabelled")["pc"].exists()

    def write_frame(self, ts: str, cloud: Cloud, jpeg: bytes | None) -> None:
        """pc (ASCII by default; the cloud's organised layout), pillar tensor, bev_image (intensity raster) and camera JPEG.

        The files are computed here and written by one background thread, so that the disk's time (27 MB a
        full-size frame, every file fsynced) overlaps the next frame's formatting; at most one frame waits.
        """
        paths = kio.frame_paths(self.staging, self.seq, ts, "unlabelled")
        points = cloud.points
        # The derived files come from the values a reader of the .pcd gets (ASCII: float64 of the printed text).
        if self.pcd_format == "ascii":
            pcd, read_back = encode_ascii_pcd(points, width=cloud.width, height=cloud.height)
        else:
            pcd, read_back = encode_pcd(points, data=self.pcd_format, width=cloud.width, height=cloud.height), points
        derived = {name: read_back[name] for name in ("x", "y", "z", "intensity", "reflectivity")}
        pillars, indices = bev.pillarize(derived)
        image = bev.bev_image_raster(derived)
        self._wait()
        self._pending = self._pool.submit(self._write_files, paths, pcd, pillars, indices, image, jpeg)
        self._pending_ts = ts

    @staticmethod
    def _write_files(paths, pcd: bytes, pillars, indices, image, jpeg: bytes | None) -> None:
        kio.write_pillars(paths["bev_tensor"], pillars, indices, overwrite=False)
        kio.write_bev_image(paths["bev_image"], image, overwrite=False)
        if jpeg is not None:
            kio.atomic_write_bytes(paths["frontal_img"], jpeg, overwrite=False)
        kio.atomic_write_bytes(paths["pc"], pcd, overwrite=False)

    def _wait(self) -> None:
        """Wait for the frame being written (its error, e.g. a full disk, is raised here)."""
        if self._pending is not None:
            pending, self._pending, self._pending_ts = self._pending, None, None
            pending.result()

    def commit(self, sensor: SensorSpec, calib: kio.Calibration) -> Path:
        """Write sensor.txt and calib_seq.txt, move the sequence into the tree, list it in the manifest."""
        self._wait()
        self._pool.shutdown()
        write_sensor(self.seq_dir, sensor)
        kio.write_calib(self.seq_dir / "calib_seq.txt", calib, overwrite=False, backup=False)
        final = self.out / "train" / self.seq
        final.parent.mkdir(exist_ok=True)
        os.rename(self.seq_dir, final)
        shutil.rmtree(self.staging)
        self.manifest.record(*(Path(d) / n for d, _, names in os.walk(final) for n in names))
        self.manifest.finish()
        return final

    def rollback(self) -> None:
        """Leave OUT as it was before the import (only what this import wrote is removed)."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        shutil.rmtree(self.staging, ignore_errors=True)
        if self.previous is not None:
            self.previous.save()
        elif not self.had_manifest:
            (self.out / kio.MANIFEST_NAME).unlink(missing_ok=True)
        for folder in reversed(self.created):
            try:
                folder.rmdir()  # only when empty: never delete what the import did not write
            except OSError:
                pass


def nominal_calibration(camera_size: tuple[int, int] | None) -> kio.Calibration:
    """A placeholder calib_seq.txt when --calib is not given: 90 degree field of view, camera at the lidar."""
    width, height = camera_size or (1920, 1200)
    f = width / 2.0
    return kio.Calibration(f, f, width / 2.0, height / 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def most_common(counts: dict) -> object:
    """The most frequent key (the first seen on ties), or None."""
    return max(counts, key=counts.get) if counts else None
