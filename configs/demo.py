"""The `klane demo` network: a CPU-sized LLDN-GFC (pillar encoder + one slim GFC-T block) that trains on the
synthetic K-Lane-Sim split in minutes on a 2-core machine. Sizes were chosen by timing on that machine."""

from klane.config import DataConfig, EvalConfig, ExperimentConfig, ModelConfig, TrainConfig


def config() -> ExperimentConfig:
    return ExperimentConfig(
        name="demo",
        model=ModelConfig(
            name="pillars-gfc-t1",
            overrides={
                "encoder_channels": 16,
                "hidden_dim": 256,
                "heads": 4,
                "dim_head": 32,
                "mlp_dim": 512,
                "c_out": 64,
                "head_hidden": 32,
            },
        ),
        data=DataConfig(workers=1, compact_pillars=True),
        train=TrainConfig(epochs=12, batch_size=4, lr=2e-3, seed=2021, val_every=4, log_every=10, ckpt_every=50,
                          threads=2),
        eval=EvalConfig(batch_size=4),
    )
