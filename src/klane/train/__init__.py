"""Training: :class:`Trainer` (Adam, cosine over all iterations, benchmark validation, exact resume, DDP).

from klane.config import load_preset
from klane.train import train, resume
train(load_preset("demo"), "runs/demo")
resume("runs/demo")          # after a crash or kill, continues bit for bit
train_or_resume(cfg, "runs/demo")  # klane train --resume auto: the same call starts or continues the run
"""

from klane.train.trainer import Trainer, TrainResult, resume, train, train_or_resume

__all__ = ["TrainResult", "Trainer", "resume", "train", "train_or_resume"]
