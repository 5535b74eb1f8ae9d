"""The `klane demo` network: a CPU-sized LLDN-GFC (Pillars-GFC-T1 with slim widths: 16-channel pillar encoder,
8 x 8 patches into a 512-d token as in the paper, one 4-head transformer block, 32-channel correlator output and a
16-wide head) that trains on the synthetic K-Lane-Sim split in minutes on a 2-core machine. Empty pillars are
dropped before batching (data.compact_pillars: same outputs, ~6x less encoder work)."""

from klane.config import DataConfig, EvalConfig, ExperimentConfig, ModelConfig, TrainConfig


def config() -> ExperimentConfig:
    return ExperimentConfig(
        name="demo",
        model=ModelConfig(
            name="pillars-gfc-t1",
            overrides={
                "encoder_channels": 16,
                "patch_size": 8,
                "hidden_dim": 512,
                "heads": 4,
                "dim_head": 32,
                "mlp_dim": 512,
                "c_out": 32,
                "head_hidden": 16,
            },
        ),
        data=DataConfig(workers=1, compact_pillars=True),
        train=TrainConfig(epochs=15, batch_size=2, lr=5e-3, seed=2021, val_every=5, log_every=10, ckpt_every=50,
                          threads=2),
        eval=EvalConfig(batch_size=4),
    )
