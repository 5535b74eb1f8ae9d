"""Where an import writes: a new sequence of a K-Lane tree, built aside and moved into place complete.

The sequence is written under ``OUT/.klane-import-new/train/seq_N/`` (a hidden, locked folder the index ignores:
:class:`klane.outputs.StagedSwap`) and renamed to ``OUT/train/seq_N/`` after its last file, so a tree never shows
half a sequence; the tree's manifest (klane-manifest.json) lists it right after. Until then OUT is as it was. An
import that fails with an error removes its folder (and OUT, when it created it); one that was killed leaves it to
the next import into OUT, which removes it (or, killed just after the rename, lists the sequence in the manifest)
before it starts, so rerunning the same command after a kill just works.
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
from klane.geometry.camera import placeholder_calibration
from klane.io.index import CALIB_FILE, SEQ_PATTERN, TEST_DESCRIPTIONS
from klane.io.pcd import encode_ascii_pcd, encode_pcd
from klane.io.sensor import SENSOR_FILE, SensorSpec, write_sensor
from klane.outputs import StagedSwap, probe_writable, staging_inside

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
    if (seq_dir := kio.sequence_paths(out, name).dir).exists():
        raise FileExistsError(f"{seq_dir}: already exists; choose another --seq (never overwritten)")
    probe_writable(out, "OUT")
    return name, not nonempty


def import_swap(out: Path) -> StagedSwap:
    """How an import adds its sequence to OUT (and how the next import recovers from a killed one)."""
    return StagedSwap(out, staging_inside(out, "import"), WRITER, commit=_list_sequence)


def _list_sequence(swap: StagedSwap) -> None:
    """The commit of an import: the moved-in sequence's files in the tree's manifest, marked complete."""
    manifest = kio.read_manifest(swap.home) or kio.Manifest(root=swap.home, writer=WRITER)
    manifest.writer = WRITER
    (swap.home / "test").mkdir(exist_ok=True)  # a new tree's (empty) test/
    descriptions = swap.home / TEST_DESCRIPTIONS
    if not descriptions.exists():  # the published test loader opens it even when test/ is empty
        kio.write_test_descriptions(descriptions, [])
        manifest.record(descriptions)
    for part in swap.parts:
        manifest.record(*(Path(d) / n for d, _, names in os.walk(swap.home / part) for n in names))
    manifest.finish()


def recover_import(out: Path) -> None:
    """Finish or remove what a killed import into ``out`` left, so that the same command can simply run again.

    Also what klane before 0.3 left: a ``.klane-import-seq_N`` folder and, after a killed first import, an empty
    test/ and an incomplete manifest listing no file (a rerun then said "pass --append", and --append "not a K-Lane
    tree"): removed.
    """
    if not out.is_dir():
        return
    import_swap(out).recover()
    legacy = [p for p in out.glob(".klane-import-seq_*") if p.is_dir() and not p.is_symlink()]
    for folder in legacy:
        if not _holds_a_staged_sequence_only(folder):
            log.warning("leaving %s alone: it holds more than an interrupted import's sequence", folder)
            continue
        log.warning("removing %s, left by an interrupted import", folder)
        shutil.rmtree(folder)
    manifest = kio.read_manifest(out) if legacy else None
    first = manifest is not None and not manifest.complete and not manifest.files
    if (
        first
        and manifest.writer.startswith("klane import-bag")
        and {p.name for p in out.iterdir()} <= {kio.MANIFEST_NAME, "test"}
        and not any((out / "test").iterdir())
    ):
        (out / kio.MANIFEST_NAME).unlink()
        (out / "test").rmdir()


_STAGED_SEQUENCE_ENTRIES = frozenset({*kio.SEQ_DATA_FOLDERS, CALIB_FILE, SENSOR_FILE})


def _holds_a_staged_sequence_only(folder: Path) -> bool:
    """Whether ``folder`` holds what klane 0.2's import staged there and nothing else: ``train/seq_N/`` with a
    sequence's own folders and files, no link anywhere."""
    if {p.name for p in folder.iterdir()} != {"train"}:
        return False
    for seq in (folder / "train").iterdir():
        if seq.is_symlink() or not seq.is_dir() or not SEQ_PATTERN.fullmatch(seq.name):
            return False
        if any(p.name not in _STAGED_SEQUENCE_ENTRIES for p in seq.iterdir()):
            return False
    return not any(os.path.islink(os.path.join(d, n)) for d, dirs, files in os.walk(folder) for n in dirs + files)


def existing_time_strings(out: Path) -> set[str]:
    """Time strings of the frames already in the tree (a new frame must not repeat one)."""
    if not (out / "train").is_dir():
        return set()
    return {f.ts for f in kio.DatasetIndex(out, strict=False).frames}


class SequenceWriter:
    """Writes the frames of one new sequence; :meth:`commit` moves it into the tree, :meth:`rollback` undoes."""

    def __init__(self, out: Path, seq: str, pcd_format: str = "ascii"):
        self.out, self.seq, self.pcd_format = out, seq, pcd_format
        self.swap = import_swap(out)
        self.staging = self.swap.staging
        self.seq_dir = kio.sequence_paths(self.staging, seq).dir
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="klane-import-writer")
        self._pending: Future | None = None
        self._pending_ts: str | None = None

    def begin(self, conditions: Iterable[str]) -> None:
        """Create the (locked) staging folder and write description.txt (proves OUT is writable)."""
        self.swap.start((f"train/{self.seq}",))
        kio.make_sequence_dirs(self.staging, self.seq)
        kio.write_description(kio.sequence_paths(self.staging, self.seq).description, list(conditions))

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
        kio.write_calib(kio.sequence_paths(self.staging, self.seq).calib, calib, overwrite=False, backup=False)
        self.swap.finish(replace=False)
        return kio.sequence_paths(self.out, self.seq).dir

    def rollback(self) -> None:
        """Leave OUT as it was before the import (only what this import wrote is removed)."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.swap.abort()


def nominal_calibration(camera_size: tuple[int, int] | None) -> kio.Calibration:
    """The calib_seq.txt written when --calib is not given: klane.geometry.camera.placeholder_calibration."""
    return placeholder_calibration(camera_size)


def most_common(counts: dict) -> object:
    """The most frequent key (the first seen on ties), or None."""
    return max(counts, key=counts.get) if counts else None
