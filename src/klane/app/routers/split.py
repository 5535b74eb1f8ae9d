"""Splits: put labelled frames into the test split with their conditions, or back into train, from the app, by
klane.io.split's rules (``klane split``: the label moves between ``train/seq_N/bev_tensor_label/`` and ``test/``,
description_frames_test.txt gains or loses the frame's line (the sequence's time and road words, then the words
given, the label's lane count), all or nothing through the split's journal), under the app's save lock."""

from __future__ import annotations

import dataclasses
import logging

from fastapi import APIRouter
from pydantic import BaseModel, StrictStr

import klane.io
from klane import constants as C
from klane.app.safety import AppError, check_writable_target
from klane.app.state import StateDep
from klane.io import split as SP

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api", tags=["split"])

MAX_FRAMES = 20000


class SplitBody(BaseModel):
    frames: list[StrictStr]
    to: StrictStr
    conditions: list[StrictStr] = []  # for "test": exactly one occ0..occ6, and lightcurve / curve / merging


@router.post("/split")
def split(body: SplitBody, state: StateDep) -> dict:
    if body.to not in SP.SPLIT_TARGETS:
        raise AppError(400, f"to {body.to!r}: expected test or train")
    if not body.frames or len(body.frames) > MAX_FRAMES:
        raise AppError(400, f"frames: expected 1 to {MAX_FRAMES} time strings")
    words = tuple(w.strip() for w in body.conditions if w.strip())
    if body.to == "train" and words:
        raise AppError(400, "conditions: only for frames put into the test split")
    if body.to == "test":
        unknown = [w for w in words if w not in C.CONDITION_WORDS or w in C.TIME_CONDITIONS + C.ROAD_CONDITIONS]
        if unknown or not words:
            raise AppError(
                400,
                f"conditions {','.join(unknown) or '(none)'}: expected exactly one of occ0..occ6 and the shape words "
                "that apply (lightcurve, curve, merging); time and road come from the sequence's description.txt",
            )
    with state.write_lock:
        recs = [state.record(ts) for ts in dict.fromkeys(body.frames)]
        for rec in recs:
            if rec.split == "unlabelled":
                raise AppError(400, f"frame {rec.ts} has no label yet; label it first (nothing was moved)")
            if not rec.seq:
                raise AppError(400, f"frame {rec.ts}: a test label without raw data in train/; it cannot move")
            target = klane.io.frame_paths(state.root, rec.seq, rec.ts, body.to)["label"]
            check_writable_target(state.root_real, target, state.root)
        check_writable_target(state.root_real, state.description_path(), state.root)
        try:
            result = SP.split_locked(state.root, frames=[r.ts for r in recs], to=body.to, conditions=words)
        except ValueError as exc:  # klane.io.split's rule refused it: nothing was moved
            message = str(exc).replace("--conditions ", "conditions ").replace("--frame ", "frame ")
            raise AppError(400, f"{message} (nothing was moved)") from None
        descs = klane.io.read_test_descriptions(state.description_path()) if body.to == "test" else {}
        for rec in recs:
            desc = descs.get(rec.ts)
            label = klane.io.frame_paths(state.root, rec.seq, rec.ts, body.to)["label"]
            state.replace_record(
                dataclasses.replace(
                    rec,
                    split=body.to,
                    conditions=desc.conditions if desc else (),
                    num_lanes=desc.num_lanes if desc else None,
                    paths=dict(rec.paths, label=label),
                )
            )
    log.info("split: %s", result.render())
    return {
        "to": body.to,
        "moved": [ts for _, ts in result.moved],
        "already": [ts for _, ts in result.already],
        "message": result.render(),
        "written": [state.rel(state.description_path())] if result.moved else [],
    }
