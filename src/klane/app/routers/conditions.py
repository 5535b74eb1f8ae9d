"""Conditions: a test frame's line of description_frames_test.txt (read, and replace that line only)."""

from __future__ import annotations

import dataclasses
import logging

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel, StrictInt, StrictStr

import klane.io
from klane.app import reading
from klane.app import validate as V
from klane.app.safety import AppError, check_version, check_writable_target, text_version
from klane.app.state import StateDep

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api/frames", tags=["conditions"])


class ConditionsBody(BaseModel):
    num_lanes: StrictInt
    conditions: list[StrictStr]
    base_version: StrictStr


@router.get("/{ts}/conditions")
def conditions(ts: str, state: StateDep) -> JSONResponse:
    rec = state.record(ts)
    line = reading.description_line(state, ts)
    version = text_version(line)
    body = {
        "ts": ts,
        "is_test": rec.split == "test",
        "exists": line is not None,
        "num_lanes": rec.num_lanes,
        "conditions": list(rec.conditions),
        "version": version,
    }
    return JSONResponse(body, headers={"ETag": f'"{version}"'})


@router.put("/{ts}/conditions")
def save_conditions(ts: str, body: ConditionsBody, state: StateDep) -> dict:
    words = V.check_conditions(body.conditions, body.num_lanes)
    with state.write_lock:
        rec = state.record(ts)
        if rec.split != "test":
            article = "an" if rec.split[:1] in ("a", "e", "i", "o", "u") else "a"  # "an unlabelled frame"
            raise AppError(400, f"frame {ts} is {article} {rec.split} frame; conditions are annotated for test frames")
        path = check_writable_target(state.root_real, state.description_path(), state.root)
        check_version(f"description of frame {ts}", body.base_version, text_version(reading.line_of(path, ts)))
        desc = klane.io.TestDescription(ts=ts, num_lanes=int(body.num_lanes), conditions=words)
        klane.io.update_test_description(path, desc)
        version = text_version(reading.line_of(path, ts))
        state.replace_record(dataclasses.replace(rec, conditions=words, num_lanes=int(body.num_lanes)))
    log.info("saved conditions of %s: %s", ts, words)
    return {"version": version, "conditions": list(words), "num_lanes": body.num_lanes, "written": [state.rel(path)]}
