"""The classical lidar lane baseline of the K-Lane paper (Appendix E): no training, no torch.

Pipeline (``HeuristicDetector.detect``): keep ROI points near the ground whose intensity (or reflectivity) is
high, cluster them with DBSCAN on (x, y), fit y = poly(x) to each cluster, and draw every fitted line within its
cluster's x extent onto the 144 x 144 label grid with the K-Lane rasterisation rule (klane.labels). Lane ids come
from each line's lateral position relative to the ego car.

Public names: ``HeuristicDetector``, ``HeuristicParams``, ``Detection``, ``points_to_columns``,
``grid_search`` (the tuning helper behind the defaults; see klane/heuristic/tuning.py). Running it over a split of
a tree is klane.predict.split's (``run_split(HeuristicPredictor(), index, split, out_dir)``, what `klane heuristic` runs).
"""

from __future__ import annotations

from klane.heuristic.detector import Detection, HeuristicDetector, HeuristicParams, points_to_columns
from klane.heuristic.tuning import grid_search

__all__ = [
    "Detection",
    "HeuristicDetector",
    "HeuristicParams",
    "grid_search",
    "points_to_columns",
]
