"""The models the page may choose among (GUI inference, like the published visualisation tool's "load ckpt"):
list them, make one active (loaded on first use and kept), run it on a frame and time it.

This is the app's own small interface; it runs models only through :mod:`klane.app.predict` (the heuristic and
checkpoint predictors), so there is one model runner. Checkpoints are loaded by ``klane.models.load_checkpoint``
(safe, weights-only loading). Choices are named by id; no request ever names a path.
"""

from __future__ import annotations

import importlib.util
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from klane.app import predict as P
from klane.app.safety import AppError
from klane.io.prediction import check_prediction

log = logging.getLogger(__name__)

CHECKPOINT_SUFFIXES = (".pt", ".pth", ".ckpt")
MAX_CHECKPOINTS = 200


@dataclass(frozen=True)
class ModelChoice:
    """One entry of the model list.

    Attributes:
        id: the name the page uses ("heuristic", "ckpt-0", ...).
        name: what the page shows.
        kind: "heuristic", "checkpoint", "folder" (a prediction folder, ``--pred-dir``) or "given" (a predictor
            handed to create_app).
        path: the checkpoint file or the prediction folder.
    """

    id: str
    name: str
    kind: str
    path: Path | None = None

    def as_json(self) -> dict:
        return {
            "id": self.id,
            "name": self.name,
            "kind": self.kind,
            "path": None if self.path is None else str(self.path),
        }


@dataclass(frozen=True)
class TimedPrediction:
    """A predictor's maps for one frame and how long the predictor took (model time, not HTTP)."""

    conf: np.ndarray  # (144, 144) float32 lane probability, label orientation
    cls: np.ndarray  # (144, 144) uint8 lane ids 0..5 / 255
    seconds: float


def find_checkpoints(folders: list[Path]) -> list[Path]:
    """Checkpoint files (*.pt, *.pth, *.ckpt) under the folders, sorted (FileNotFoundError for a missing folder)."""
    found: list[Path] = []
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: checkpoint folder not found (--ckpt-dir)")
        found += sorted(p for p in folder.rglob("*") if p.suffix in CHECKPOINT_SUFFIXES and p.is_file())
    if len(found) > MAX_CHECKPOINTS:
        log.warning("%d checkpoints found; listing the first %d", len(found), MAX_CHECKPOINTS)
    return found[:MAX_CHECKPOINTS]


def heuristic_available() -> bool:
    """Whether the model-free heuristic can be offered (checked without importing it: that needs torch)."""
    return importlib.util.find_spec("klane.heuristic") is not None


class ModelCatalog:
    """The model list, the active model, and timed, serialised predictions.

    Args:
        checkpoints: checkpoint files to offer (loaded when chosen).
        heuristic: offer the model-free heuristic detector.
        given: a ready predictor (tests, embedding); offered as the first choice and made active.
        pred_dirs: prediction folders (``<ts>.npz`` of any method, ``klane app --pred-dir``), each offered under its
            folder's name.
    """

    def __init__(self, checkpoints: list[Path] = (), heuristic: bool = False, given=None, pred_dirs: list[Path] = ()):
        self.choices: list[ModelChoice] = []
        self._loaded: dict[str, object] = {}
        if given is not None:
            self.choices.append(ModelChoice("given", str(given.name), "given"))
            self._loaded["given"] = given
        if heuristic:
            self.choices.append(ModelChoice("heuristic", "heuristic (model-free)", "heuristic"))
        for k, path in enumerate(checkpoints):
            path = Path(path)
            self.choices.append(ModelChoice(f"ckpt-{k}", f"{path.parent.name}/{path.name}", "checkpoint", path))
        for k, folder in enumerate(pred_dirs):
            folder = Path(folder)
            self.choices.append(ModelChoice(f"pred-{k}", f"{folder.name} (prediction folder)", "folder", folder))
        self.active: ModelChoice | None = self.choices[0] if given is not None else None
        self.load_seconds: dict[str, float] = {}
        self._times: dict[str, list[float]] = {}
        self._lock = threading.Lock()  # one model call at a time: honest timings, no concurrent torch calls

    # -- choosing --------------------------------------------------------------------------------------------
    def choice(self, model_id: str) -> ModelChoice:
        for c in self.choices:
            if c.id == model_id:
                return c
        raise AppError(404, f"no model {model_id!r}; choose from {', '.join(c.id for c in self.choices) or 'none'}")

    def select(self, model_id: str | None) -> ModelChoice | None:
        """Make a model active (loading it if needed); None unloads the choice (no model)."""
        if model_id is None:
            self.active = None
            return None
        choice = self.choice(model_id)
        with self._lock:
            if choice.id not in self._loaded:
                start = time.perf_counter()
                self._loaded[choice.id] = self._load(choice)
                self.load_seconds[choice.id] = time.perf_counter() - start
            self.active = choice
        return choice

    @staticmethod
    def _load(choice: ModelChoice):
        if choice.kind == "heuristic":
            return P.heuristic_predictor()
        if choice.kind == "folder":
            return P.folder_predictor(choice.path)
        try:
            return P.checkpoint_predictor(choice.path)
        except (ValueError, FileNotFoundError, KeyError, RuntimeError) as exc:
            raise AppError(422, f"{choice.path}: cannot load this checkpoint: {exc}") from None

    @property
    def predictor(self):
        """The active predictor object (None when no model is active)."""
        return None if self.active is None else self._loaded.get(self.active.id)

    # -- running ---------------------------------------------------------------------------------------------
    def predict(self, record) -> TimedPrediction:
        """Run the active model on a frame (ValueError/FileNotFoundError from the predictor pass through)."""
        choice, predictor = self.active, self.predictor
        if predictor is None:
            raise AppError(404, "no model loaded; choose one in the model list (or start with --ckpt / --model)")
        with self._lock:
            start = time.perf_counter()
            out = predictor.predict(record)
            seconds = time.perf_counter() - start
        checked = check_prediction(out, predictor.name)  # klane.io.prediction's one check
        conf, cls = checked["conf"], checked["cls"]
        self._times.setdefault(choice.id, []).append(seconds)
        return TimedPrediction(conf, cls, seconds)

    def timing(self, model_id: str) -> dict:
        """Mean model time per frame so far (ms, fps) and the load time of a model."""
        times = self._times.get(model_id, [])
        mean = float(np.mean(times)) if times else None
        return {
            "frames": len(times),
            "mean_ms": None if mean is None else mean * 1e3,
            "fps": None if not mean else 1.0 / mean,
            "load_ms": None if model_id not in self.load_seconds else self.load_seconds[model_id] * 1e3,
        }

    def as_json(self) -> dict:
        active = self.active
        pred = self.predictor
        return {
            "choices": [c.as_json() for c in self.choices],
            "active": None if active is None else active.id,
            "name": None if pred is None else pred.name,
            "explain": pred is not None and getattr(pred, "model", None) is not None,
            "timing": None if active is None else self.timing(active.id),
        }


def check_pred_dirs(pred_dirs: list[str]) -> list[Path]:
    """The ``--pred-dir`` folders, each a folder holding ``<ts>.npz`` files, names unique (the page names a folder
    by its name).

    Raises:
        FileNotFoundError: a folder that does not exist.
        ValueError: not a folder, no ``<ts>.npz`` in it, or two folders of one name.
    """
    out: list[Path] = []
    for given in pred_dirs:
        folder = Path(given)
        if not folder.exists():
            raise FileNotFoundError(f"{folder}: prediction folder not found (--pred-dir)")
        if not folder.is_dir():
            raise ValueError(f"{folder}: not a folder; --pred-dir takes a folder of <ts>.npz prediction files")
        if not any(p.suffix == ".npz" for p in folder.iterdir()):
            raise ValueError(f"{folder}: no <ts>.npz prediction file in it (--pred-dir)")
        if any(p.name == folder.name for p in out):
            raise ValueError(f"{folder}: a second --pred-dir named {folder.name!r}; the page names folders by name")
        out.append(folder)
    return out


def _checkpoint_path(text: str) -> Path:
    """A --ckpt value as a file: the file itself, or the file of a zoo model of that name when no such file exists."""
    path = Path(text)
    if path.exists():
        return path
    from klane.models.zoo import zoo_model, zoo_names

    return zoo_model(text).path if text in zoo_names() else path


def _default_prelabeller() -> list[Path]:
    """The shipped pre-labeller's file, or nothing when it (or torch, to run it) is not installed."""
    if importlib.util.find_spec("torch") is None:
        return []
    from klane.models.zoo import DEFAULT_PRELABELLER, zoo_model

    path = zoo_model(DEFAULT_PRELABELLER).path
    if not path.is_file():
        log.warning(
            "klane's default pre-labeller %s is not installed (%s); no model is active", DEFAULT_PRELABELLER, path
        )
        return []
    return [path]


def build_catalog(
    checkpoints: list[str], folders: list[str], start_heuristic: bool = False, pred_dirs: list[str] = ()
) -> ModelCatalog:
    """The model list of ``klane app``: the heuristic (when installed), the checkpoints given and found, and the
    prediction folders (``--pred-dir``).

    The first of ``checkpoints`` (a file or a zoo name, ``sim-drives``) is loaded now (a bad file is an error at
    start, naming it); with ``start_heuristic`` the heuristic is active instead; with neither, the first prediction
    folder; with none of them, klane's shipped pre-labeller (klane.models.zoo.DEFAULT_PRELABELLER) when installed.

    Raises:
        FileNotFoundError: a checkpoint or folder that does not exist.
        ValueError: a checkpoint that cannot be loaded, a prediction folder without predictions.
    """
    paths = [_checkpoint_path(p) for p in checkpoints]
    for path in paths:
        if not path.is_file():
            raise FileNotFoundError(f"{path}: checkpoint not found (--ckpt)")
    preds = check_pred_dirs(list(pred_dirs))
    if not (paths or start_heuristic or preds):
        paths = _default_prelabeller()
    found = [p for p in find_checkpoints([Path(f) for f in folders]) if p not in paths]
    catalog = ModelCatalog(paths + found, heuristic=start_heuristic or heuristic_available(), pred_dirs=preds)
    try:
        if start_heuristic:
            catalog.select("heuristic")
        elif paths:
            catalog.select(catalog.choices[[c.path for c in catalog.choices].index(paths[0])].id)
        elif preds:
            catalog.select(next(c.id for c in catalog.choices if c.kind == "folder"))
    except AppError as exc:
        raise ValueError(exc.message) from None
    return catalog
