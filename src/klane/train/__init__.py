"""Training: :class:`Trainer` (Adam, cosine over all iterations, benchmark validation, exact resume, DDP).

    from klane.config import load_preset
    from klane.train import train, resume
    train(load_preset("demo"), "runs/demo")
    resume("runs/demo")          # after a crash or kill, continues bit for bit
"""

from klane.train.trainer import Trainer, TrainResult, resume, train

__all__ = ["TrainResult", "Trainer", "resume", "train"]
