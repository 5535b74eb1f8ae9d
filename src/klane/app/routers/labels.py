"""Labels: a frame's label with editable polylines, the live preview, and saving (versioned, atomic)."""

from __future__ import annotations

import dataclasses
import logging
import os

import numpy as np
from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel, StrictFloat, StrictInt, StrictStr

import klane.io
from klane import constants as C
from klane.app import reading
from klane.app import validate as V
from klane.app.editing import editable_polylines, merge_unchanged
from klane.app.safety import MAX_BYTES, AppError, check_inside, check_version, check_writable_target, file_version
from klane.app.saving import save_label_files
from klane.app.state import StateDep
from klane.geometry import labels as L
from klane.io import vertices as VX
from klane.io.files import read_regular

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api", tags=["labels"])


# Strict types: a coordinate is a JSON number, never a string or a boolean that pydantic would convert.
Lanes = dict[str, list[list[StrictFloat]]]


class LabelBody(BaseModel):
    lanes: Lanes
    base_version: StrictStr
    unchanged: list[StrictInt] = []  # lanes left as loaded: they keep their cells from the current label


class PreviewBody(BaseModel):
    lanes: Lanes


def _polylines_json(polylines) -> dict[str, list[list[float]]]:
    return {
        str(int(k)): [[round(float(x), 4), round(float(y), 4)] for x, y in np.asarray(v).reshape(-1, 2)]
        for k, v in polylines.items()
        if len(v)
    }


def _label_to_save(state, paths: dict, polylines: dict, unchanged: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """The label and label image a save writes (lanes left as loaded keep their cells: editing.merge_unchanged)."""
    if not unchanged:
        return L.rasterize_polylines(polylines), L.render_label_image(polylines)
    try:
        old = klane.io.read_label(check_inside(state.root_real, paths["label"], state.root))
        image_path = paths["bev_image_label"]
        old_image = None
        if image_path.exists():
            old_image = _released_label_image(
                klane.io.read_bev_image_label(check_inside(state.root_real, image_path, state.root)), image_path
            )
    except FileNotFoundError:
        raise AppError(400, f"lanes {unchanged} are named unchanged but the frame has no label yet") from None
    except ValueError as exc:
        raise reading.bad_file(exc) from None
    missing = [k for k in unchanged if not (L.grid_of(old) == k).any()]
    if missing:
        raise AppError(400, f"lanes {missing} are named unchanged but are not in the current label")
    return merge_unchanged(polylines, unchanged, old, old_image)


def _released_label_image(image: np.ndarray, path) -> np.ndarray | None:
    """The current label image in the released palette: older klane colours remapped (klane upgrade's rule); None
    (unchanged lanes then keep their cells from the label) when it holds colours of neither palette."""
    try:
        return klane.io.upgrade_label_image(image)
    except ValueError:
        log.warning("%s: colours of neither lane palette; unchanged lanes keep their cells from the label", path)
        return None


def _read_label(state, paths: dict) -> np.ndarray:
    try:
        return klane.io.read_label(check_inside(state.root_real, paths["label"], state.root))
    except ValueError as exc:
        raise reading.bad_file(exc) from None


def _editable(state, version: str, lab: np.ndarray) -> tuple[dict, list[int]]:
    """The label's editable polylines (JSON) and exact lanes, cached by the label's version (the fit is the slow
    part of the label request)."""
    hit = state.edit_cache.get(version)
    if hit is None:
        polylines, exact = editable_polylines(lab)
        hit = (_polylines_json(polylines), exact)
        state.edit_cache.put(version, hit)
    return hit


def _saved_vertices(state, rec, paths: dict, version: str, lab: np.ndarray) -> tuple[dict, list[int]] | None:
    """The labeller's own vertices of the label (klane.io.vertices) for the lanes it holds, and which of them give
    back exactly their cells; None when the frame has no sidecar for this version of the label."""
    if not rec.seq:
        return None
    sidecar = check_inside(state.root_real, VX.vertices_path(state.root, rec.seq, rec.ts), state.root)
    if not sidecar.parent.is_dir():  # none kept, or a file where the folder goes (a save names it)
        return None
    key = ("vertices", file_version(sidecar, MAX_BYTES["vertices"]), version)
    hit = state.edit_cache.get(key)
    if hit is None:
        try:
            lanes = VX.read_vertices(sidecar, read_regular(paths["label"], MAX_BYTES["label"]))
        except ValueError as exc:
            log.warning("%s", exc)  # a broken sidecar only costs the labeller's vertices: the lanes are refitted
            lanes = None
        grid = L.grid_of(lab)
        present = {int(k) for k in np.unique(grid) if k < C.NUM_LANES}
        if lanes is None or set(lanes) != present:
            hit = (None,)
        else:
            drawn = {k: np.asarray(v) for k, v in lanes.items()}
            exact = [
                k
                for k in sorted(drawn)
                if np.array_equal(L.grid_of(L.rasterize_polylines({k: drawn[k]})) == k, grid == k)
            ]
            hit = (_polylines_json(drawn), exact)
        state.edit_cache.put(key, hit)
    return None if hit[0] is None else hit


def frame_polylines(state, rec, version: str | None = None) -> tuple[np.ndarray, dict, list[int], str] | None:
    """A labelled frame's label and its lanes as the editor opens them: the labeller's saved vertices when kept,
    else polylines fitted to the cells; with the exact lanes and where the vertices came from ("saved" or
    "fitted"). None when the frame has no label. ``version``: the label's (reading.label_version), if known."""
    paths = state.write_paths(rec)
    if not paths["label"].exists():
        return None
    version = version or reading.label_version(paths)
    lab = _read_label(state, paths)
    saved = _saved_vertices(state, rec, paths, version, lab)
    if saved is not None:
        return lab, saved[0], saved[1], "saved"
    polylines, exact = _editable(state, version, lab)
    return lab, polylines, exact, "fitted"


def warm_label(state, rec) -> None:
    """Fill the editable-polyline cache of a frame the page may show next (:meth:`AppState.prefetch`)."""
    frame_polylines(state, rec)


def _vertices_target(state, rec, polylines: dict) -> tuple:
    """The labeller's vertices to keep beside the label (klane.io.vertices): (sidecar, ts, lanes) for
    saving.save_label_files, which writes them with the label pickle and image, all or none."""
    sidecar = check_writable_target(state.root_real, VX.vertices_path(state.root, rec.seq, rec.ts), state.root)
    if os.path.lexists(sidecar.parent) and not sidecar.parent.is_dir():
        raise AppError(
            409,
            f"{state.rel(sidecar.parent)}: not a folder, where klane keeps the labeller's vertices; "
            "move it away (nothing was written)",
        )
    return sidecar, rec.ts, {k: np.asarray(v).tolist() for k, v in polylines.items()}


@router.get("/frames/{ts}/label")
def label(ts: str, state: StateDep) -> JSONResponse:
    rec = state.record(ts)
    paths = state.write_paths(rec)
    version = reading.label_version(paths)
    body = {"ts": ts, "exists": False, "version": version, "label": None, "polylines": {}, "exact_lanes": []}
    body.update(path=state.rel(paths["label"]), vertices=None)
    lanes = frame_polylines(state, rec, version)
    if lanes is not None:
        lab, polylines, exact, source = lanes
        body.update(
            exists=True, label=lab.reshape(-1).tolist(), polylines=polylines, exact_lanes=exact, vertices=source
        )
    return JSONResponse(body, headers={"ETag": f'"{version}"'})


@router.post("/label/preview")
def preview(body: PreviewBody) -> dict:
    lab = L.rasterize_polylines(V.parse_lanes(body.lanes))
    return {"label": lab.reshape(-1).tolist(), "problems": L.validate_label(lab)}


@router.put("/frames/{ts}/label")
def save_label(ts: str, body: LabelBody, state: StateDep) -> dict:
    polylines = V.parse_lanes(body.lanes)
    unchanged = V.check_unchanged(body.unchanged)
    with state.write_lock:
        rec = state.record(ts)
        if not rec.seq:
            raise AppError(400, f"frame {ts} has no sequence folder (only test/ holds it): nothing to label on")
        paths = state.write_paths(rec)
        for key in ("label", "bev_image_label"):
            check_writable_target(state.root_real, paths[key], state.root)
        vertices = _vertices_target(state, rec, polylines)
        check_version(f"label of frame {ts}", body.base_version, reading.label_version(paths))
        lab, image = _label_to_save(state, paths, polylines, unchanged)
        try:
            save_label_files(
                paths, lab, image, vertices, root=state.root
            )  # all or none, the labeller's vertices with them
        except FileExistsError as exc:  # another writer (not a klane app) created it between our check and the write
            raise AppError(409, f"{exc} (nothing overwritten; reload the frame)") from None
        version = reading.label_version(paths)
        present = dict(rec.paths, label=paths["label"], bev_image_label=paths["bev_image_label"])
        split = rec.split if rec.split in C.LABELLED_SPLITS else "train"
        kinds = {k: present[k] for k in klane.io.FILE_KINDS if k in present}
        state.replace_record(dataclasses.replace(rec, split=split, paths=kinds))
    log.info("saved label of %s: %s", ts, sorted(polylines))
    return {
        "version": version,
        "written": [state.rel(paths["label"]), state.rel(paths["bev_image_label"])],
        "vertices": state.rel(vertices[0]),
        "lanes": sorted(polylines),
    }
