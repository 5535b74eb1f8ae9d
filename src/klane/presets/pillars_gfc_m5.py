"""Table-1 row pillars-gfc-m5: the paper's training (klane/presets/_paper.py)."""

from klane.config import ExperimentConfig
from klane.presets._paper import paper


def config() -> ExperimentConfig:
    return paper("pillars-gfc-m5")
