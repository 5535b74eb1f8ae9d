"""Review: each frame's review state (unlabelled, labelled, reviewed, needs-fix; klane.io.review), per-sequence
progress, and setting a frame's state (versioned by its label: a review of a label that changed meanwhile is
refused)."""

from __future__ import annotations

import logging
from collections import Counter

from fastapi import APIRouter
from pydantic import BaseModel, StrictStr

from klane.app import reading
from klane.app.safety import MAX_BYTES, AppError, check_inside, check_version, check_writable_target
from klane.app.state import AppState, StateDep
from klane.io import review as RV
from klane.io.files import read_regular

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api", tags=["review"])


class ReviewBody(BaseModel):
    state: StrictStr
    base_version: StrictStr  # the label version the reviewer looked at (GET /api/frames/{ts}: versions.label)


def _states(state: AppState, seq: str, recs: list) -> dict[str, str]:
    """ts -> review state of ``recs`` (frames of sequence ``seq``)."""
    if not seq:  # a test label without raw files: nowhere to keep a review, so never reviewed
        return {rec.ts: "unlabelled" if rec.split == "unlabelled" else "labelled" for rec in recs}
    check_inside(state.root_real, RV.review_path(state.root, seq), state.root)
    labels = {}
    for rec in recs:
        label = state.write_paths(rec)["label"]
        labels[rec.ts] = check_inside(state.root_real, label, state.root) if label.exists() else None
    try:
        return RV.sequence_states(state.root, seq, labels)
    except ValueError as exc:
        log.warning("%s", exc)  # a broken review file: nothing counts as reviewed until it is rewritten
        return {ts: "unlabelled" if label is None else "labelled" for ts, label in labels.items()}


@router.get("/review")
def review(state: StateDep) -> dict:
    """Per sequence, how many frames are in each state, and the frames reviewed or needing a fix (the others are
    labelled or unlabelled as the frame list's split says)."""
    by_seq: dict[str, list] = {}
    for rec in state.frames:
        by_seq.setdefault(rec.seq, []).append(rec)
    sequences, frames = {}, {}
    for seq, recs in by_seq.items():
        states = _states(state, seq, recs)
        counts = Counter(states.values())
        sequences[seq or "(none)"] = {s: counts.get(s, 0) for s in RV.STATES} | {"total": len(recs)}
        frames.update({ts: s for ts, s in states.items() if s in RV.KEPT_STATES})
    return {"states": list(RV.STATES), "sequences": sequences, "frames": frames}


@router.get("/frames/{ts}/review")
def frame_review(ts: str, state: StateDep) -> dict:
    rec = state.record(ts)
    return {
        "ts": ts,
        "state": _states(state, rec.seq, [rec])[ts],
        "version": reading.label_version(state.write_paths(rec)),
    }


@router.put("/frames/{ts}/review")
def set_review(ts: str, body: ReviewBody, state: StateDep) -> dict:
    if body.state not in ("labelled", *RV.KEPT_STATES):
        raise AppError(400, f"review state {body.state!r}: expected reviewed, needs-fix or labelled")
    with state.write_lock:
        rec = state.record(ts)
        if not rec.seq:
            raise AppError(400, f"frame {ts} has no sequence folder (only test/ holds it): nowhere to keep a review")
        paths = state.write_paths(rec)
        if not paths["label"].exists():
            raise AppError(400, f"frame {ts} has no label yet: label it before reviewing it")
        check_version(f"label of frame {ts}", body.base_version, reading.label_version(paths))
        path = check_writable_target(state.root_real, RV.review_path(state.root, rec.seq), state.root)
        if path.parent.exists() and not path.parent.is_dir():
            raise AppError(409, f"{state.rel(path.parent)}: not a folder, where klane keeps review states")
        label = read_regular(check_inside(state.root_real, paths["label"], state.root), MAX_BYTES["label"])
        try:
            RV.set_state(path, ts, body.state, label)
        except ValueError as exc:  # the review file there is not one klane wrote: never overwritten
            raise AppError(409, f"{exc}; move it away (nothing was written)") from None
    log.info("review of %s: %s", ts, body.state)
    return {"ts": ts, "state": body.state, "written": [state.rel(path)]}
