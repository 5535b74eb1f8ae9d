"""klane.models: the paper's lidar lane detection networks (LLDN-GFC and the RNF CNN counterparts).

Public API: ``names()``, ``build(name_or_config, **fields)``, ``ModelConfig`` / ``model_config`` (the typed configs,
from klane.config.model), ``LaneNet`` (forward contract in lane_net.py), ``losses.lane_loss``, ``save_checkpoint`` /
``load_checkpoint``, ``prepare_for_inference``, ``count_parameters``, ``count_flops``. Stage contracts: see the
encoders/, backbones/ and heads/ package docstrings.
"""

from klane.config.model import ModelConfig, model_config
from klane.models.build import build, names
from klane.models.checkpoint import CKPT_FORMAT, load_checkpoint, read_checkpoint, save_checkpoint
from klane.models.cost import count_flops, count_parameters, dummy_batch
from klane.models.fuse import prepare_for_inference
from klane.models.lane_net import LaneNet

__all__ = [
    "CKPT_FORMAT",
    "LaneNet",
    "ModelConfig",
    "build",
    "count_flops",
    "count_parameters",
    "dummy_batch",
    "load_checkpoint",
    "model_config",
    "names",
    "prepare_for_inference",
    "read_checkpoint",
    "save_checkpoint",
]
