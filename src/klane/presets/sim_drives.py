"""One of the two K-Lane-Sim networks of klane's model zoo (``sim-drives``): the demo's CPU-sized LLDN-GFC
(Proj14-GFC-T1, 320,688 parameters, 1.3 MB) trained on many short drives instead of a few long ones, so that it
learns lanes rather than roads. ``sim-drives-rnf`` (the same with an RNF-S13 correlator) is what ``klane app``
pre-labels with when no other checkpoint is named; this one is the paper's GFC side of their comparison.

The recipe (docs/sim.md#the-shipped-models; disk about 9 GB with the input cache):

    klane synth simdrives --frames 2000 --seed 28 --drive-frames 2 --frame-gap 25m \\
        --test-split drives --test-fraction 0.05 --lean --pcd-format binary_compressed --workers 2
    klane train --config sim-drives --data-root simdrives --out runs/sim-drives

The tree's test split is its held-out drives (100 frames): training validates on them after every epoch and keeps
the best as best.pt; no evaluation seed (bench/bench_generalise.py's fresh seeds) is seen. Optimisation as the
demo's (Adam lr 4e-3, batch 2, cosine, gradient norm clipped at 5), 4 epochs (3800 steps; the wall time on a shared
2-core machine: docs/sim.md#the-shipped-models).
"""

from dataclasses import replace

from klane.config import DataConfig, ExperimentConfig, TrainConfig
from klane.presets.demo import config as demo_config


def config() -> ExperimentConfig:
    demo = demo_config()
    epochs = 4
    return replace(
        demo,
        name="sim-drives",
        data=DataConfig(workers=1, compact_pillars=True, val_split="test"),
        train=TrainConfig(epochs=epochs, batch_size=2, lr=4e-3, threads=2, grad_clip=5.0),
    )
