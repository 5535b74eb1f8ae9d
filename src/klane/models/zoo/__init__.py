"""klane's model zoo: networks shipped inside the package, loadable by name wherever a checkpoint is taken
(``--ckpt sim-drives-rnf`` in eval, infer, explain, export and the app; ``load_checkpoint("sim-drives-rnf")``).
Each is named after the preset that trained it (``klane train --config NAME``).

A name is looked up only when no file of that name exists (a file ``./sim-drives`` wins). The weights are klane
checkpoints (klane-ckpt-1, weights only, no optimiser state) in this folder, package data of the wheel.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

ZOO_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class ZooModel:
    """One shipped network: its name (its preset's; the file is ``<name>.pt``), what it is, and how it was trained
    and measured (docs/sim.md)."""

    name: str
    network: str
    parameters: int
    recipe: str
    about: str

    @property
    def file(self) -> str:
        return f"{self.name}.pt"

    @property
    def path(self) -> Path:
        return ZOO_DIR / self.file


RECIPE_TREE = (
    "klane synth simdrives --frames 2000 --seed 28 --drive-frames 2 --frame-gap 25m --test-split drives "
    "--test-fraction 0.05 --lean --pcd-format binary_compressed"
)
ZOO = (
    ZooModel(
        name="sim-drives-rnf",
        network="proj14-rnf-s13 (a demo-size RNF-S13)",
        parameters=399_024,
        recipe=f"{RECIPE_TREE}; klane train --config sim-drives-rnf --data-root simdrives",
        about="trained on about 950 short K-Lane-Sim drives; scored on unseen drives by bench/bench_generalise.py",
    ),
    ZooModel(
        name="sim-drives",
        network="proj14-gfc-t1 (the demo-size LLDN-GFC)",
        parameters=320_688,
        recipe=f"{RECIPE_TREE}; klane train --config sim-drives --data-root simdrives",
        about="the same drives and training with the demo's GFC correlator (the paper's ordering on unseen drives)",
    ),
)
# What klane app pre-labels with when no --ckpt, --model or --pred-dir is given.
DEFAULT_PRELABELLER = "sim-drives-rnf"


def zoo_names() -> list[str]:
    return [m.name for m in ZOO]


def zoo_model(name: str) -> ZooModel:
    for m in ZOO:
        if m.name == name:
            return m
    raise KeyError(f"no model {name!r} in klane's zoo; choose from {', '.join(zoo_names())}")


def resolve_checkpoint(path_or_name: str | os.PathLike) -> Path:
    """The checkpoint file a ``--ckpt`` value names: the file itself when it exists, else a zoo model's file.

    Raises:
        FileNotFoundError: neither a file nor a zoo name, or a zoo model whose file is not installed.
    """
    path = Path(path_or_name)
    if path.exists():
        return path
    text = str(path_or_name)
    if text in zoo_names():
        shipped = zoo_model(text).path
        if not shipped.is_file():
            raise FileNotFoundError(f"{text}: klane's zoo model is not installed here ({shipped} is missing)")
        return shipped
    raise FileNotFoundError(f"{text}: checkpoint not found (a file, or a zoo model: {', '.join(zoo_names())})")
