"""``GET /api/info``: the dataset summary, the model, and the vocabulary and colours the page draws with."""

from __future__ import annotations

from fastapi import APIRouter

import klane.io
from klane import constants as C
from klane.app import panel
from klane.app.palette import SHOWN_LANE_COLOURS, palette_info
from klane.app.reading import grid_info
from klane.app.state import StateDep
from klane.geometry.camera import CALIB_FIELDS, CALIB_RANGES, placeholder_calibration
from klane.io.text import EXCLUSIVE_CONDITIONS, MAX_EDITED_LANES

router = APIRouter(prefix="/api", tags=["info"])

SPLITS = C.SPLITS
# The frame list's condition filter: the condition words plus "normal" (no lightcurve, curve or merging).
FILTER_WORDS = C.TIME_CONDITIONS + C.ROAD_CONDITIONS + ("normal",) + C.SHAPE_CONDITIONS + C.OCC_CONDITIONS


@router.get("/info")
def info(state: StateDep) -> dict:
    splits = {s: 0 for s in SPLITS}
    for rec in state.frames:
        splits[rec.split] = splits.get(rec.split, 0) + 1
    pred = state.predictor
    return {
        "root": str(state.root),
        "frames": len(state.frames),
        "splits": splits,
        "sequences": list(state.index.sequences),
        "problems": list(state.problems),
        "model": None if pred is None else {"name": pred.name, "explain": panel.explain_available(state)},
        "models": state.models.as_json() | {"explain": panel.explain_available(state)},
        "conditions": {
            "time": list(C.TIME_CONDITIONS),
            "road": list(C.ROAD_CONDITIONS),
            "shape": list(C.SHAPE_CONDITIONS),
            "occ": list(C.OCC_CONDITIONS),
            "exclusive": [list(group) for group in EXCLUSIVE_CONDITIONS],
            "max_lanes": MAX_EDITED_LANES,
        },
        "filter_words": list(FILTER_WORDS),
        "lane_colours": [list(c) for c in SHOWN_LANE_COLOURS],  # the page's; files keep C.LANE_COLOURS
        "palette": palette_info(),
        "file_kinds": list(klane.io.FILE_KINDS),
        "calib_ranges": {k: {"min": lo, "max": hi, "unit": unit} for k, (lo, hi, unit) in CALIB_RANGES.items()},
        "grid": grid_info(),
        "calib_fields": list(CALIB_FIELDS),
        "calib_placeholder": placeholder_calibration().as_dict(),  # what the calibration form starts from
    }
