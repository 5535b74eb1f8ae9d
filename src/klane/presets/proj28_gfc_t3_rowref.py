"""The published RowRef network (configs/Proj28_GFC-T3_RowRef_82_73.py of the K-Lane devkit, 82.73 F1): Proj28-GFC-T3
with the row-wise lane correlation head, trained as published: Adam lr 1e-4, batch 4, 35 epochs, cosine annealing over
all iterations, seed 2021 (the Table-1 presets' training, klane/presets/_paper.py, with 35 epochs at 1e-4). The
network's default ``head.faithful`` True keeps the published write-back rows (``--set model.head.faithful=False`` for
the fixed head)."""

from klane.config import ExperimentConfig
from klane.presets._paper import paper


def config() -> ExperimentConfig:
    return paper("proj28-gfc-t3-rowref", epochs=35, lr=1e-4)
