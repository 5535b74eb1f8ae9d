"""Table-1 row proj28-rnf-c13: the paper's training (klane/presets/_paper.py)."""

from klane.config import ExperimentConfig
from klane.presets._paper import paper


def config() -> ExperimentConfig:
    return paper("proj28-rnf-c13")
