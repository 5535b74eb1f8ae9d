"""``klane upgrade ROOT``: rewrite the labelling images of an older klane tree in the released forms, in place.

Older klane wrote bev_image as an RGB picture and bev_image_label in RGB visualisation colours; the released
dataset (and klane now) holds the pre-processor's float32 intensity raster and the labelling tool's BGR
drawing (docs/labelling-files.md). The upgrade touches only files in an older form:

- bev_image (RGB picture): recomputed from the frame's point cloud (klane.geometry.bev.bev_image_raster, as
  ``klane synth`` and ``klane import-bag`` write it). Without a point cloud it is kept as it is and reported.
- bev_image_label (older colours): every pixel of lane k's old colour takes the tool's colour of lane k; nothing
  is redrawn, so the drawing a user made is kept pixel for pixel. A label image holding a colour of neither
  palette is left alone and reported.

Each file is replaced atomically (a temp file renamed over it); every other file stays byte-identical. The
labels themselves are never touched. klane-manifest.json records the run: marked incomplete before the first
write and complete after the last (a killed upgrade says so in ``klane check``; running it again finishes the
job). A rewritten file that the manifest listed as written by klane stays listed, with its new size and time,
and so does a recomputed bev_image; a label image klane did not write (a hand label) is not listed, so that
``klane synth --overwrite`` keeps refusing to delete it.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import klane
from klane.constants import BEV_IMAGE_LEGACY_RGB, LABEL_IMAGE_LEGACY_RGB
from klane.geometry.bev import bev_image_raster
from klane.io.index import DatasetIndex, FrameRecord
from klane.io.manifest import read_manifest, start_manifest
from klane.io.pcd import read_pcd
from klane.io.pickles import (
    label_image_form,
    read_bev_image,
    read_bev_image_label,
    upgrade_label_image,
    write_bev_image,
    write_bev_image_label,
)
from klane.outputs import probe_writable

log = logging.getLogger(__name__)

WRITER = f"klane upgrade {klane.__version__}"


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


def upgrade_tree(root: str | os.PathLike, dry_run: bool = False) -> UpgradeReport:
    """Rewrite the tree's older-form bev_image and bev_image_label files in place (the module docstring).

    Raises:
        FileNotFoundError: ``root`` is not a K-Lane tree folder.
        ValueError: a folder to write into is not writable (before anything is written), or the manifest is bad.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder (expected a K-Lane root holding train/)")
    if not (root / "train").is_dir():
        raise FileNotFoundError(f"{root}: not a K-Lane tree (no train/ folder)")
    index = DatasetIndex(root, strict=False)
    report = UpgradeReport(root=root, dry_run=dry_run)
    jobs = _plan(index, report)
    if dry_run or not jobs:
        report.rewritten = [job.path for job in jobs]
        return report
    before = read_manifest(root)
    for folder in sorted({job.path.parent for job in jobs} | {root}):
        probe_writable(folder, option="ROOT", target=root)
    manifest = start_manifest(root, WRITER)
    for job in jobs:
        listed = before is not None and before.unchanged(job.path)
        try:
            content = _new_content(job)
        except (ValueError, OSError) as exc:
            report.problems.append((job.path, _reason(exc, job.path)))
            continue
        if job.kind == "bev_image":
            write_bev_image(job.path, content, overwrite=True)
        else:
            write_bev_image_label(job.path, content, overwrite=True)
        report.rewritten.append(job.path)
        if job.kind == "bev_image" or listed:
            manifest.record(job.path)
        log.debug("upgraded %s", job.path)
    manifest.finish()
    return report
