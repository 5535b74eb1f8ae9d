"""A preset for the trainer tests: TinyNet on the fake dataset, no validation, a checkpoint every 2 steps."""

from klane.config import DataConfig, ExperimentConfig, ModelConfig, TrainConfig


def config() -> ExperimentConfig:
    return ExperimentConfig(
        name="tiny",
        model=ModelConfig(name="train_fakes:TinyNet"),
        data=DataConfig(source="train_fakes:make_dataset", source_args={"n": 12}, workers=0),
        train=TrainConfig(
            epochs=2, batch_size=2, lr=1e-2, seed=7, val_every=0, log_every=1, ckpt_every=2, progress=False, threads=1
        ),
    )
