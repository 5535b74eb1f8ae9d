"""The `klane demo` network: a CPU-sized LLDN-GFC (Pillars-GFC-T1 with slim widths: 16-channel pillar encoder,
4 x 4 patches into 128-d tokens (8 channels per cell after the unflatten, as the paper's 8 x 8 x 512), one 2-head
transformer block, 32-channel correlator output and a 16-wide head) that trains on the synthetic K-Lane-Sim split in minutes on a 2-core machine. Empty pillars are
dropped before batching (data.compact_pillars: same outputs, ~6x less encoder work)."""

from klane.config import DataConfig, EvalConfig, ExperimentConfig, ModelConfig, TrainConfig


def config() -> ExperimentConfig:
    return ExperimentConfig(
        name="demo",
        model=ModelConfig(
            name="pillars-gfc-t1",
            overrides={
                "encoder_channels": 16,
                "patch_size": 4,
                "hidden_dim": 128,
                "heads": 2,
                "dim_head": 32,
                "mlp_dim": 256,
                "c_out": 32,
                "head_hidden": 16,
            },
        ),
        data=DataConfig(workers=1, compact_pillars=True),
        # Batch 1 and lr 1e-2: the most optimiser steps per CPU second (measured: batch 2 / lr 5e-3 plateaued).
        train=TrainConfig(epochs=16, batch_size=1, lr=1e-2, seed=2021, val_every=4, log_every=10, ckpt_every=100,
                          threads=2),
        eval=EvalConfig(batch_size=4),
    )
