"""Ego motion: the transform between two frames of a sequence and the accumulated BEV (klane.app.motion)."""

from __future__ import annotations

from fastapi import APIRouter, Query
from fastapi.responses import Response

from klane.app import motion
from klane.app.state import StateDep

router = APIRouter(prefix="/api/frames", tags=["motion"])


@router.get("/{ts}/ego")
def ego(ts: str, state: StateDep, source: str = Query(..., alias="from")) -> dict:
    """The 2D transform (3 x 3, metres) taking points of frame ``from`` into frame ``ts``."""
    rec, src = state.record(ts), state.record(source)
    return {"ts": ts, "from": source, "matrix": motion.transform(state, rec, src).round(9).tolist()}


@router.get("/{ts}/bev_accum.png")
def bev_accum(ts: str, state: StateDep, n: int = 3, style: str = "tool") -> Response:
    png, frames = motion.accumulated_png(state, state.record(ts), n, style)
    return Response(png, media_type="image/png", headers={"X-Frames": str(frames)})
