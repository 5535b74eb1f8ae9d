"""The published K-Lane checkpoints, one entry each, and which of them a file is (``klane convert-official``).

Both are linked from the devkit's Model Zoo (one Google Drive folder,
https://drive.google.com/drive/folders/14QHSxbCsUEf0FYZIa3j_uMFcLmMDwQmB). A file is recognised by its layout:
every key and shape of the published network (klane.models.official's strict mapping), read with weights_only.
Where a file's size and SHA-256 are recorded here its bytes are checked too; they are not recorded yet (the files
could not be downloaded where this klane was built), so a recognised layout is said to be unverified bytes.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import torch


@dataclass(frozen=True)
class PublishedCheckpoint:
    """One published checkpoint: its exact file name, the klane network it loads into, the devkit's conf F1, and its
    size (bytes) and SHA-256 where recorded (None: not recorded)."""

    file: str
    name: str
    network: str
    conf_f1: str
    size: int | None = None
    sha256: str | None = None


PUBLISHED = (
    # the devkit's configs/Proj28_GFC-T3_Seg_82_11.py; the Model Zoo lists LLDN-GFC at 82.12 (the file name rounds
    # down to 82_11)
    PublishedCheckpoint("Proj28_GFC-T3_Seg_82_11.pth", "proj28-gfc-t3", "LLDN-GFC (grid-segmentation head)", "82.12"),
    # the file the devkit's validate_gpu_0.py loads (configs/Proj28_GFC-T3_RowRef_82_73.pth); Model Zoo: 82.74
    PublishedCheckpoint(
        "Proj28_GFC-T3_RowRef_82_73.pth", "proj28-gfc-t3-rowref", "RLLDN-LC (row-wise head, RowRef)", "82.73"
    ),
)


@dataclass(frozen=True)
class Recognised:
    """What a file is: the published checkpoint whose layout it has (None: none of them), why not each of the
    others, its size and SHA-256, and whether they are the recorded ones (None: nothing recorded to compare)."""

    path: str
    checkpoint: PublishedCheckpoint | None
    problems: dict[str, str]
    size: int
    sha256: str
    bytes_match: bool | None

    def render(self) -> str:
        head = f"{self.path}: {self.size:,} bytes, SHA-256 {self.sha256}"
        if self.checkpoint is None:
            why = "; ".join(f"{file}: {problem}" for file, problem in self.problems.items())
            return f"{head}; none of the published checkpoints ({why})"
        c = self.checkpoint
        line = f"{head}; the layout of the published {c.file} ({c.network}, every key and shape)"
        if self.bytes_match is None:
            return line + "; its published size and SHA-256 are not recorded in klane, so the bytes are unverified"
        if self.bytes_match:
            return line + "; size and SHA-256 are the published file's"
        return line + f"; NOT the published bytes (size {c.size:,}, SHA-256 {c.sha256}): retrained or edited weights"


def file_digest(path: str | os.PathLike) -> tuple[int, str]:
    """(size in bytes, SHA-256 hex) of a file, read in 1 MB blocks."""
    digest, size = hashlib.sha256(), 0
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            digest.update(block)
            size += len(block)
    return size, digest.hexdigest()


def layout_problem(state: dict, checkpoint: PublishedCheckpoint) -> str | None:
    """Why a bare published state dict (``module.`` stripped) is not ``checkpoint``'s layout, or None when it is."""
    from klane.models import official
    from klane.models.build import build

    with torch.device("meta"):
        model = build(checkpoint.name)
    rowref = checkpoint.name.endswith("-rowref")
    rules = (official.ROW_KEY_RULES, official._ROW_INVERSE, official.REPLAYED) if rowref else ()
    try:
        official.convert_state_dict(state, model, "file", *rules)
    except ValueError as exc:
        return str(exc).removeprefix("file: ")
    return None


def read_state(path: str | os.PathLike) -> dict:
    """The bare state dict of a published checkpoint file (``{'net': ...}`` unwrapped, ``module.`` stripped),
    read with weights_only."""
    from klane.models.official import _state_dict_of

    return _state_dict_of(path, str(path))


def recognise(path: str | os.PathLike, state: dict | None = None) -> Recognised:
    """Which published checkpoint the file ``path`` is, by its layout (``state``: its bare state dict when the caller
    read it already), and whether its bytes are the recorded ones."""
    if state is None:
        state = read_state(path)
    size, sha = file_digest(path)
    problems: dict[str, str] = {}
    found = None
    for checkpoint in PUBLISHED:
        problem = layout_problem(state, checkpoint)
        if problem is None:
            found = checkpoint
            break
        problems[checkpoint.file] = problem
    match = None
    if found is not None and found.sha256 is not None:
        match = (size, sha) == (found.size, found.sha256)
    return Recognised(str(Path(path)), found, problems, size, sha, match)
