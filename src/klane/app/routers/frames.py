"""Frames: the (filtered, paged) frame list, one frame's details, and its BEV picture, camera image and points."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Query
from fastapi.responses import FileResponse, Response

from klane import constants as C
from klane.app import reading
from klane.app.routers.info import FILTER_WORDS, SPLITS
from klane.app.routers.labels import warm_label
from klane.app.safety import ABSENT, AppError, text_version
from klane.app.state import AppState, StateDep

router = APIRouter(prefix="/api/frames", tags=["frames"])

MAX_PAGE = 1000
PAGE = 200  # the page's first request


def _frame_words(state: AppState, rec, seen: dict[str, tuple[str, ...]]) -> tuple[str, ...]:
    """Condition words used for filtering: the test frame's own, else its sequence's description (read once per
    sequence and request: ``seen``)."""
    if rec.conditions:
        return tuple(rec.conditions)
    if rec.seq not in seen:
        seen[rec.seq] = tuple(reading.seq_words(state, rec.seq))
    return seen[rec.seq]


def _parse_filter(cond: str) -> list[str]:
    words = [w.strip() for w in cond.split(",") if w.strip()]
    for w in words:
        if w not in FILTER_WORDS:
            raise AppError(400, f"unknown condition word {w!r}; expected one of {', '.join(FILTER_WORDS)}")
    return words


def _matches(words: tuple[str, ...], wanted: list[str]) -> bool:
    """Whether a frame with ``words`` counts in every wanted group, by the benchmark's rule (a frame without words
    is in no group, so not "normal")."""
    return set(wanted) <= set(C.condition_groups(words))


def filtered_frames(state: AppState, split: str = "", seq: str = "", cond: str = "") -> list:
    """The frames that pass the list's filters (400/404 on an unknown split, sequence or word)."""
    if split and split not in SPLITS:
        raise AppError(400, f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    if seq:
        state.sequence(seq)
    wanted = _parse_filter(cond)
    recs = state.split_frames(split) if split else state.frames
    if seq:
        recs = [rec for rec in recs if rec.seq == seq]
    if wanted:
        seen: dict[str, tuple[str, ...]] = {}
        recs = [rec for rec in recs if _matches(_frame_words(state, rec, seen), wanted)]
    return recs


@router.get("")
def frames(
    state: StateDep,
    split: str = "",
    seq: str = "",
    cond: str = "",
    offset: int = Query(0, ge=0),
    limit: int = Query(PAGE, ge=1, le=MAX_PAGE),
) -> dict:
    recs = filtered_frames(state, split, seq, cond)
    page = recs[offset : offset + limit]
    return {"total": len(recs), "offset": offset, "limit": limit, "frames": [reading.frame_summary(r) for r in page]}


@router.get("/{ts}")
def frame(ts: str, state: StateDep) -> dict:
    rec = state.record(ts)
    paths = state.write_paths(rec)
    calib, calib_version = reading.read_calib(state, rec.seq) if rec.seq else (None, ABSENT)
    words, problem = reading.seq_description(state, rec.seq)
    problems = [problem] if problem else []
    try:
        conditions_version = text_version(reading.description_line(state, ts))
    except AppError as exc:
        problems.append(exc.message)
        conditions_version = ABSENT
    state.prefetch(reading.bev_png, state.neighbours(rec))  # the BEV of the frames the page may show next
    state.prefetch(warm_label, state.neighbours(rec))  # and their label fit
    out = reading.frame_summary(rec)
    out.update(
        description=words,
        problems=problems,
        calibration=calib,
        calibration_nominal=reading.calib_is_nominal(calib),
        versions={"label": reading.label_version(paths), "calib": calib_version, "conditions": conditions_version},
        label_target=state.rel(paths["label"]),
        model=None if state.predictor is None else state.predictor.name,
    )
    return out


@router.get("/{ts}/bev.png")
def bev_png(ts: str, state: StateDep, style: str = "tool") -> Response:
    return Response(reading.bev_png(state, state.record(ts), style), media_type="image/png")


@router.get("/{ts}/camera.jpg")
def camera(ts: str, state: StateDep) -> FileResponse:
    path = state.frame_file(state.record(ts), "frontal_img")
    return FileResponse(path, media_type="image/jpeg" if path.suffix.lower() in (".jpg", ".jpeg") else None)


@router.get("/{ts}/points.bin")
def points(
    ts: str, state: StateDep, max_points: int = Query(C.POINTS_PER_FRAME, ge=1, le=4 * C.POINTS_PER_FRAME)
) -> Response:
    arr = reading.points(state, state.record(ts))
    if len(arr) > max_points:
        arr = arr[np.linspace(0, len(arr) - 1, max_points).astype(np.int64)]
    return Response(
        arr.tobytes(),
        media_type="application/octet-stream",
        headers={"X-Point-Count": str(len(arr)), "X-Point-Fields": "x,y,z,intensity"},
    )
