"""A preset for command tests on a real K-Lane tree (train_fakes.make_tree): a slim pillars LLDN, 1 epoch,
validation on the test split, the data root given with --data-root."""

from klane.config import DataConfig, EvalConfig, ExperimentConfig, TrainConfig, model_config


def config() -> ExperimentConfig:
    return ExperimentConfig(
        name="tiny-tree",
        model=model_config(
            "pillars-gfc-t1",
            encoder={"out_channels": 8},
            backbone={"patch_size": 4, "hidden_dim": 128, "heads": 2, "dim_head": 32, "mlp_dim": 128, "c_out": 16},
            head={"hidden": 16},
        ),
        data=DataConfig(workers=0),
        train=TrainConfig(epochs=1, batch_size=2, lr=4e-3, seed=3, val_every=1, log_every=1, threads=1, progress=False),
        eval=EvalConfig(batch_size=2),
    )
