"""The io -> torch bridge: a Dataset over a K-Lane tree, an exact preprocessing cache, and collate.

Items are dicts of numpy arrays (``proj`` or ``pillars``/``pillar_indices``, ``label``, ``index``);
:func:`collate` turns a list of them into the model's batch dict of tensors.
"""

from klane.data.cache import CACHE_VERSION, InputCache
from klane.data.dataset import LaneDataset, build_dataset, collate, load_inputs

__all__ = ["CACHE_VERSION", "InputCache", "LaneDataset", "build_dataset", "collate", "load_inputs"]
