"""Calibration: a sequence's calib_seq.txt (read, and save with a numbered backup of the previous file)."""

from __future__ import annotations

import logging

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel, StrictFloat, StrictStr

import klane.io
from klane.app import reading
from klane.app import validate as V
from klane.app.safety import MAX_BYTES, check_version, check_writable_target, file_version
from klane.app.saving import replace_with_backup
from klane.app.state import StateDep

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api/sequences", tags=["calibration"])


class CalibBody(BaseModel):
    values: dict[str, StrictFloat]
    base_version: StrictStr


@router.get("/{seq}/calib")
def calib(seq: str, state: StateDep) -> JSONResponse:
    state.sequence(seq)
    values, version = reading.read_calib(state, seq)
    body = {
        "seq": seq,
        "exists": values is not None,
        "values": values,
        "nominal": reading.calib_is_nominal(values),
        "version": version,
        "path": state.rel(state.calib_path(seq)),
    }
    return JSONResponse(body, headers={"ETag": f'"{version}"'})


@router.put("/{seq}/calib")
def save_calib(seq: str, body: CalibBody, state: StateDep) -> dict:
    calib = V.check_calib(body.values)
    with state.write_lock:
        state.sequence(seq)
        path = check_writable_target(state.root_real, state.calib_path(seq), state.root)
        check_version(f"calibration of {seq}", body.base_version, file_version(path, MAX_BYTES["calib"]))
        backup = replace_with_backup(path, lambda p: klane.io.write_calib(p, calib, overwrite=True, backup=False))
        version = file_version(path, MAX_BYTES["calib"])
    log.info("saved calibration of %s (backup %s)", seq, backup)
    backup = None if backup is None else state.rel(backup)
    values = calib.as_dict()
    return {
        "version": version,
        "values": values,
        "nominal": reading.calib_is_nominal(values),
        "written": [state.rel(path)],
        "backup": backup,
    }
