"""Optional inference for the app: the predictors of klane.predict (a network checkpoint or the heuristic).

A predictor has ``name``, ``predict(record) -> {"conf", "cls"}`` (label orientation, decoded with
klane.io.prediction's rule) and ``model`` (a torch module or None; a module enables the Explain panel).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from klane.geometry.labels import grid_to_polylines

log = logging.getLogger(__name__)


def heuristic_predictor(**params):
    """The model-free heuristic (klane.predict.predictor.HeuristicPredictor)."""
    from klane.predict.predictor import HeuristicPredictor  # no torch on the heuristic's road

    return HeuristicPredictor(**params)


def folder_predictor(folder: str | Path):
    """A folder of ``<ts>.npz`` predictions of any method (klane.predict.predictor.FolderPredictor; no torch)."""
    from klane.predict.predictor import FolderPredictor

    return FolderPredictor(folder)


def checkpoint_predictor(path: str | Path):
    """A klane checkpoint on the CPU (FileNotFoundError / ValueError name the file)."""
    from klane.predict.network import NetworkPredictor  # torch: only when the app predicts

    predictor = NetworkPredictor.from_checkpoint(path, device="cpu")
    log.info("loaded %s (%s)", path, predictor.name)
    return predictor


def grid_polylines(ids: np.ndarray) -> dict[int, list[list[float]]]:
    """Lane polylines (x, y metres, one point per row, x ascending, 4 decimals) of a (144, 144) id grid."""
    return {lane: np.round(xy, 4).tolist() for lane, xy in grid_to_polylines(ids).items()}
