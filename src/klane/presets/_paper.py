"""What the Table-1 presets share: the paper's training (Adam 2e-4, batch 4, 60 epochs, cosine over all iterations,
seed 2021 -- TrainConfig's defaults) with validation every 5 epochs, a checkpoint every 500 steps and 4 loader
workers. Validation runs on train sequences held out of training (DataConfig's ``val_split="heldout"``); the
published code picked best.pt on the test split, ``--set data.val_split=test``. A preset states only its network and what else differs. Not a preset itself (the leading underscore)."""

from __future__ import annotations

import dataclasses

from klane.config import DataConfig, ExperimentConfig, ModelConfig, TrainConfig

DATA = DataConfig(workers=4)
TRAIN = TrainConfig(val_every=5, ckpt_every=500)


def paper(network: str, model: ModelConfig | None = None, **train) -> ExperimentConfig:
    """The Table-1 experiment of ``network`` (its default ModelConfig unless ``model``), TrainConfig fields set
    from ``train``."""
    return ExperimentConfig(
        name=network,
        model=model or ModelConfig.named(network),
        data=DATA,
        train=dataclasses.replace(TRAIN, **train),
    )
