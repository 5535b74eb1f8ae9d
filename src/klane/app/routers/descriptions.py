"""The whole description_frames_test.txt as text (the published tool's description editor): read it, check a draft,
and save it (versioned, atomic, the previous file kept as a numbered backup). Only a file that klane.io reads
without a problem is saved."""

from __future__ import annotations

import dataclasses
import logging

from fastapi import APIRouter
from pydantic import BaseModel, StrictStr

from klane.app.safety import (
    ABSENT,
    MAX_BYTES,
    AppError,
    check_inside,
    check_version,
    check_writable_target,
    file_version,
)
from klane.app.saving import replace_with_backup
from klane.app.state import AppState, StateDep
from klane.atomic import atomic_write_text
from klane.io.files import read_regular
from klane.io.text import parse_test_descriptions

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api/descriptions", tags=["descriptions"])

MAX_SHOWN_PROBLEMS = 20


class DraftBody(BaseModel):
    text: StrictStr


class SaveBody(BaseModel):
    text: StrictStr
    base_version: StrictStr


def _problems(state: AppState, text: str) -> tuple[dict, list[str], list[str]]:
    descs, problems = parse_test_descriptions(text, state.description_path().name)
    test = {rec.ts for rec in state.frames if rec.split == "test"}
    problems += _breaking(state, descs, test)
    undescribed = sorted(test - set(descs))
    notes = [f"{len(undescribed)} test frame(s) without a line, e.g. {undescribed[0]}"] if undescribed else []
    return descs, problems, notes


def _breaking(state: AppState, descs: dict, test: set[str]) -> list[str]:
    """What the draft changes that ``klane check`` would then report as a broken tree: a new line for a frame
    without a label in test/ ("described but has no label in test/"), or the line of a test frame gone ("test
    label has no line"). Lines the file holds already stay acceptable (a tree's existing state is not refused)."""
    current, _ = parse_test_descriptions(_read(state)[0], state.description_path().name)
    out = []
    for ts in descs:
        if ts in test or ts in current:
            continue
        try:
            rec = state.record(ts)
        except AppError:
            rec = None
        if rec is None:
            why = "no frame of the tree has that time string"
        elif rec.split == "unlabelled":
            why = "the frame has no label yet; label it, then put it into the test split (Conditions tab)"
        else:
            why = "it is a train frame; put it into the test split first (Conditions tab, or klane split)"
        out.append(
            f"frame {ts}: a line for a frame without a label in test/ makes `klane check` report the tree broken: {why}"
        )
    for ts in sorted((test & set(current)) - set(descs)):
        out.append(
            f"frame {ts}: a test frame's line removed makes `klane check` report the tree broken (test label has no "
            "line); keep its line, or move the frame back to train (klane split --to train)"
        )
    return out


def _read(state: AppState) -> tuple[str, str]:
    path = check_inside(state.root_real, state.description_path(), state.root)
    version = file_version(path, MAX_BYTES["descriptions"])
    if version == ABSENT:
        return "", version
    try:
        return read_regular(path, MAX_BYTES["descriptions"]).decode("utf-8"), version
    except UnicodeDecodeError as exc:
        raise AppError(422, f"{state.rel(path)}: not UTF-8 text ({exc})") from None


@router.get("")
def descriptions(state: StateDep) -> dict:
    text, version = _read(state)
    _, problems, notes = _problems(state, text)
    return {
        "text": text,
        "version": version,
        "path": state.rel(state.description_path()),
        "problems": problems[:MAX_SHOWN_PROBLEMS],
        "notes": notes,
    }


@router.post("/check")
def check(body: DraftBody, state: StateDep) -> dict:
    descs, problems, notes = _problems(state, body.text)
    return {"lines": len(descs), "problems": problems[:MAX_SHOWN_PROBLEMS], "notes": notes}


@router.put("")
def save(body: SaveBody, state: StateDep) -> dict:
    descs, problems, _ = _problems(state, body.text)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise AppError(400, f"{problems[0]}{more}; nothing was written")
    with state.write_lock:
        path = check_writable_target(state.root_real, state.description_path(), state.root)
        check_version(state.rel(path), body.base_version, file_version(path, MAX_BYTES["descriptions"]))
        backup = replace_with_backup(path, lambda p: atomic_write_text(p, body.text, overwrite=True))
        version = file_version(path, MAX_BYTES["descriptions"])
        changed = 0
        for rec in state.frames:
            if rec.split != "test":
                continue
            desc = descs.get(rec.ts)
            words, lanes = (desc.conditions, desc.num_lanes) if desc else ((), None)
            if (words, lanes) != (rec.conditions, rec.num_lanes):
                state.replace_record(dataclasses.replace(rec, conditions=words, num_lanes=lanes))
                changed += 1
    log.info("saved %s (%d lines, %d frames changed)", path, len(descs), changed)
    return {
        "version": version,
        "written": [state.rel(path)],
        "backup": None if backup is None else state.rel(backup),
        "lines": len(descs),
        "changed": changed,
    }
