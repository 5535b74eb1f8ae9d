"""Starting points for labelling a frame: the lanes of the nearest labelled frame of its sequence (previous or
next), or the active model's lanes as editable polylines with lane ids. Nothing is written: the page shows them as
not yet saved work until the labeller saves."""

from __future__ import annotations

import logging

import numpy as np
from fastapi import APIRouter, Query

from klane.app import motion, reading, scoring
from klane.app.proposals import proposal_lanes
from klane.app.routers.labels import frame_polylines
from klane.app.routers.predictions import predict_frame
from klane.app.safety import AppError
from klane.app.state import AppState, StateDep

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api/frames", tags=["labels"])

SOURCES = ("previous", "next", "model")


def neighbour_labelled(state: AppState, rec, direction: str):
    """The nearest frame of ``rec``'s sequence before (``"previous"``) or after (``"next"``) it, in time, that has a
    label; None when there is none."""
    frames = [r for r in state.frames if r.seq == rec.seq and r.seq]
    pos = next(i for i, r in enumerate(frames) if r.ts == rec.ts)
    order = reversed(frames[:pos]) if direction == "previous" else frames[pos + 1 :]
    return next((r for r in order if r.has("label")), None)


def _paint_cloud(state: AppState, rec) -> np.ndarray | None:
    """The frame's returns for laying proposals onto the paint; None without a readable cloud (the proposals are
    then the network's lanes alone)."""
    if not rec.has("pc"):
        return None
    try:
        return reading.points(state, rec)
    except AppError as exc:
        log.warning("proposals of %s without the cloud: %s", rec.ts, exc)
        return None


def model_polylines(state: AppState, rec) -> tuple[dict[str, list[list[float]]], str]:
    """The active model's lanes on the frame as proposals (klane.app.proposals: lines fitted to the predicted cells
    and laid onto the cloud's paint; lane id -> [[x, y], ...] metres) and its name (AppError 404 without a model,
    422 when the prediction fails)."""
    conf, cls, _ = predict_frame(state, rec)
    _, ids = scoring.decoded(conf, cls)
    lanes = proposal_lanes(conf, ids, _paint_cloud(state, rec))
    return {str(k): np.round(v, 4).tolist() for k, v in sorted(lanes.items())}, state.models.predictor.name


@router.get("/{ts}/start")
def start(ts: str, state: StateDep, source: str = Query("previous")) -> dict:
    """Lanes to start labelling frame ``ts`` from (``source``: previous / next labelled frame, or the model)."""
    rec = state.record(ts)
    if source not in SOURCES:
        raise AppError(400, f"unknown start source {source!r}; expected one of {', '.join(SOURCES)}")
    out = {"ts": ts, "source": source, "from_ts": None, "polylines": {}, "model": None, "ego_motion": None, "drift": {}}
    if source == "model":
        out["polylines"], out["model"] = model_polylines(state, rec)
        return out
    other = neighbour_labelled(state, rec, source) if rec.seq else None
    if other is not None:
        lanes = frame_polylines(state, other)
        if lanes is not None:  # moved by the ego motion between the frames (klane.app.motion), when known
            polylines, moved = motion.carry_lanes(state, rec, other, lanes[1])
            out.update(
                from_ts=other.ts, polylines=polylines, ego_motion=moved, drift=motion.drift_of(state, rec, polylines)
            )
    return out
