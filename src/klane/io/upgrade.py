"""``klane upgrade ROOT``: rewrite the labelling images of an older klane tree in the released forms, in place.

Older klane wrote bev_image as an RGB picture and bev_image_label in RGB visualisation colours; the released
dataset (and klane now) holds the pre-processor's float32 intensity raster and the labelling tool's BGR
drawing (docs/labelling-files.md). The upgrade touches only files in an older form:

- bev_image (RGB picture): recomputed from the frame's point cloud (klane.geometry.bev.bev_image_raster, as
  ``klane synth`` and ``klane import-bag`` write it). Without a point cloud it is kept as it is and reported.
- bev_image_label (older colours): every pixel of lane k's old colour takes the tool's colour of lane k; nothing
  is redrawn, so the drawing a user made is kept pixel for pixel. A label image holding a colour of neither
  palette is left alone and reported.

Each file is replaced atomically (a temp file of upgrade's own, ``.klane-upgrade.<name>.<8>.tmp``, renamed over
it); every other file stays byte-identical. The labels themselves are never touched. Each file is read (a label
image) and replaced holding the tree lock every writer of the tree takes (klane.journal.TreeLock, the app's
saves too): an app save waits for the file being upgraded, and an upgrade never writes an older image over a
label image the app just saved. An app starting meanwhile removes only its own temps. A rerun removes a killed
upgrade's temps first. A file to rewrite that is a link, or lies outside the tree, is refused before anything is
written. klane-manifest.json records the run: marked incomplete before the first
write and complete after the last (a killed upgrade says so in ``klane check``; running it again finishes the
job). A rewritten file that the manifest listed as written by klane stays listed, with its new size and time,
and so does a recomputed bev_image; a label image klane did not write (a hand label) is not listed, so that
``klane synth --overwrite`` keeps refusing to delete it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import klane
from klane.atomic import remove_stale_temps, write_together
from klane.constants import BEV_IMAGE_LEGACY_RGB, LABEL_IMAGE_LEGACY_RGB
from klane.errors import InputError
from klane.geometry.bev import bev_image_raster
from klane.io.index import DatasetIndex, FrameRecord
from klane.io.manifest import MANIFEST_NAME, read_manifest, start_manifest
from klane.io.pcd import read_pcd
from klane.io.pickles import (
    label_image_form,
    read_bev_image,
    read_bev_image_label,
    upgrade_label_image,
    write_bev_image,
    write_bev_image_label,
)
from klane.journal import LOCK_WAIT_S, TreeBusyError, TreeLock
from klane.outputs import probe_writable

log = logging.getLogger(__name__)

WRITER = f"klane upgrade {klane.__version__}"
LOG_NAME = ".klane-upgrade.log"  # the files a run rewrote that the manifest lists, one JSON line each, until it ends
MAX_LOG_BYTES = 64 * 1024 * 1024
TEMP_PREFIX = "klane-upgrade."  # upgrade's temps, .klane-upgrade.<name>.<8>.tmp: named apart from the app's


@dataclass
class UpgradeReport:
    """What :func:`upgrade_tree` did (or, with ``dry_run``, would do).

    Attributes:
        rewritten: files rewritten in the released form (to be rewritten, in a dry run).
        kept: (file, why) older-form files left as they are (a bev_image without a point cloud).
        problems: (file, why) files that could not be read or upgraded; nothing was written for them.
        released: files already in the released form (untouched).
    """

    root: Path
    dry_run: bool = False
    rewritten: list[Path] = field(default_factory=list)
    kept: list[tuple[Path, str]] = field(default_factory=list)
    problems: list[tuple[Path, str]] = field(default_factory=list)
    released: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    def render(self) -> str:
        verb = "would rewrite" if self.dry_run else "rewrote"
        head = (
            f"{self.root}: {verb} {len(self.rewritten)} file(s) in the released form; "
            f"{self.released} already released, {len(self.kept)} kept, {len(self.problems)} problem(s)"
        )
        lines = [head]
        lines += [f"  {verb}: {p}" for p in self.rewritten]
        lines += [f"  kept: {p}: {why}" for p, why in self.kept]
        lines += [f"  problem: {p}: {why}" for p, why in self.problems]
        return "\n".join(lines)


@dataclass(frozen=True)
class _Job:
    path: Path
    kind: str  # "bev_image" or "bev_image_label"
    frame: FrameRecord


def _plan(index: DatasetIndex, report: UpgradeReport) -> list[_Job]:
    """The older-form files of the tree (reading each once); problems and kept files go into ``report``."""
    jobs = []
    for frame in index.frames:
        for kind in ("bev_image", "bev_image_label"):
            path = frame.paths.get(kind)
            if path is None:
                continue
            try:
                if kind == "bev_image":
                    legacy = read_bev_image(path).form == BEV_IMAGE_LEGACY_RGB
                else:
                    form = label_image_form(read_bev_image_label(path))
                    if form is None:
                        raise ValueError(
                            f"{path}: holds colours of neither the labelling tool's nor older klane's lane palette; "
                            "left alone"
                        )
                    legacy = form == LABEL_IMAGE_LEGACY_RGB
            except (ValueError, OSError) as exc:
                report.problems.append((path, _reason(exc, path)))
                continue
            if not legacy:
                report.released += 1
            elif kind == "bev_image" and not frame.has("pc"):
                report.kept.append((path, "no point cloud to recompute the intensity raster from"))
            else:
                jobs.append(_Job(path, kind, frame))
    return jobs


def _reason(exc: BaseException, path: Path) -> str:
    text = str(exc)
    return text[len(str(path)) + 2 :] if text.startswith(f"{path}: ") else text


def _new_content(job: _Job):
    if job.kind == "bev_image":
        return bev_image_raster(read_pcd(job.frame.paths["pc"]))
    return upgrade_label_image(read_bev_image_label(job.path))


def _links_out(root: Path, jobs: list[_Job]) -> list[str]:
    """Files the upgrade would rewrite that are links, or lie in a folder that resolves outside the tree."""
    real_root = os.path.realpath(root)
    found = []
    for job in jobs:
        real = os.path.realpath(job.path)
        if os.path.commonpath([real_root, real]) != real_root:
            found.append(f"{job.path} resolves to {real}, outside the tree")
        elif os.path.islink(job.path):
            found.append(f"{job.path} is a link (to {real})")
    return found


def _folders(index: DatasetIndex) -> list[Path]:
    """The folders the upgrade writes into: each sequence's bev_image/ and bev_image_label/."""
    return [index.sequence_dir(seq) / kind for seq in index.sequences for kind in ("bev_image", "bev_image_label")]


def remove_leftovers(index: DatasetIndex) -> list[Path]:
    """Remove the temp files a killed upgrade left (``.klane-upgrade.<name>.<8>.tmp``, and the manifest's
    ``.klane-manifest.json.<8>.tmp``; plain files only); call it holding the tree lock (an upgrade's temps exist
    only while it holds the lock)."""
    removed = [p for folder in _folders(index) for p in remove_stale_temps(folder, [TEMP_PREFIX])]
    removed += remove_stale_temps(index.root, [MANIFEST_NAME])  # the manifest's, when the kill hit its write
    for path in removed:
        log.warning("removed %s, a temp file left by an interrupted klane upgrade", path)
    return removed


def upgrade_tree(root: str | os.PathLike, dry_run: bool = False, lock_wait_s: float = LOCK_WAIT_S) -> UpgradeReport:
    """Rewrite the tree's older-form bev_image and bev_image_label files in place (the module docstring).

    Raises:
        FileNotFoundError: ``root`` is not a K-Lane tree folder.
        ValueError: a file to rewrite is a link or lies outside the tree, a folder to write into is not writable
            (both before anything is written), the manifest is bad, or another writer of the tree (``klane app``
            saving) held the tree lock for ``lock_wait_s``.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder (expected a K-Lane root holding train/)")
    if not (root / "train").is_dir():
        raise FileNotFoundError(f"{root}: not a K-Lane tree (no train/ folder)")
    index = DatasetIndex(root, strict=False)
    report = UpgradeReport(root=root, dry_run=dry_run)
    jobs = _plan(index, report)
    links = _links_out(root, jobs)
    if links:
        more = f" (and {len(links) - 1} more)" if len(links) > 1 else ""
        raise ValueError(
            f"{links[0]}{more}: klane upgrade rewrites files in place and writes nothing through a link; replace "
            "the link by a copy of the file, then run it again (nothing was written)"
        )
    if dry_run:
        report.rewritten = [job.path for job in jobs]
        return report
    lock = TreeLock(root, wait_s=lock_wait_s)
    with _holding(lock, root):  # a torn app save finished first (klane.journal); a killed upgrade's temps removed
        remove_leftovers(index)
    before = read_manifest(root)
    resuming = before is not None and not before.complete and before.writer.startswith("klane upgrade")
    if not jobs and not resuming:
        return report
    for folder in sorted({job.path.parent for job in jobs} | {root}):
        probe_writable(folder, option="ROOT", target=root)
    manifest = start_manifest(root, WRITER)
    if resuming:  # what the killed run rewrote and had not yet saved in the manifest
        _replay_log(root, manifest)
    with open(root / LOG_NAME, "a" if resuming else "w", encoding="utf-8") as done:
        _run_jobs(jobs, lock, root, before, manifest, report, done)
    manifest.finish()
    (root / LOG_NAME).unlink(missing_ok=True)
    return report


def _run_jobs(jobs, lock, root, before, manifest, report, done) -> None:
    for job in jobs:
        listed = before is not None and before.unchanged(job.path)
        try:
            content = _new_content(job) if job.kind == "bev_image" else None  # the slow part, outside the lock
            with _holding(lock, root):
                if job.kind == "bev_image_label":  # read under the lock: an app save may have replaced it
                    image = read_bev_image_label(job.path)
                    if label_image_form(image) != LABEL_IMAGE_LEGACY_RGB:
                        report.released += 1
                        continue
                    content = upgrade_label_image(image)
                _write(job, content)
        except (ValueError, OSError) as exc:
            report.problems.append((job.path, _reason(exc, job.path)))
            continue
        report.rewritten.append(job.path)
        if job.kind == "bev_image" or listed:
            manifest.record(job.path)
            st = job.path.stat()
            rel = job.path.resolve().relative_to(root.resolve()).as_posix()
            done.write(json.dumps([rel, st.st_size, st.st_mtime_ns]) + "\n")
            done.flush()  # a kill now keeps it: the rerun lists the file (the manifest is saved only at the end)
        log.debug("upgraded %s", job.path)


def _replay_log(root: Path, manifest) -> None:
    """List in ``manifest`` the files a killed upgrade rewrote (its log), each only if it is still as written."""
    try:
        with open(root / LOG_NAME, "rb") as f:
            text = f.read(MAX_LOG_BYTES).decode("utf-8", errors="replace")
    except OSError:
        return
    for line in text.splitlines():
        try:
            rel, size, mtime_ns = json.loads(line)
            path = root / rel
            if ".." in Path(rel).parts or Path(rel).is_absolute():
                continue
            st = path.stat()
            if (st.st_size, st.st_mtime_ns) == (size, mtime_ns):
                manifest.record(path)
        except (ValueError, TypeError, OSError):
            continue


@contextlib.contextmanager
def _holding(lock: TreeLock, root: Path):
    try:
        lock.__enter__()
    except TreeBusyError:
        raise InputError(
            f"{root}: another klane writer (klane app saving) held the tree for {lock.wait_s:.0f} s; run klane "
            "upgrade again (a rerun finishes the job)"
        ) from None
    try:
        yield
    finally:
        lock.__exit__(None, None, None)


def _write(job: _Job, content) -> None:
    """Replace the file by ``content`` through a temp of upgrade's own (``.klane-upgrade.<name>.<8>.tmp``), which
    an app's stale-temp removal never takes."""
    if job.kind == "bev_image":
        write = lambda p: write_bev_image(p, content, overwrite=True)
    else:
        write = lambda p: write_bev_image_label(p, content, overwrite=True)
    write_together([(job.path, write, False)], temp_prefix=TEMP_PREFIX)
