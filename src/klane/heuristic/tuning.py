"""Grid search of the heuristic's parameters on labelled frames (how the defaults were chosen).

``bench/tune_heuristic.py`` runs it on K-Lane-Sim train frames; the winning values became the
``HeuristicParams`` defaults.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from klane.constants import BACKGROUND
from klane.heuristic.detector import HeuristicDetector

log = logging.getLogger(__name__)

# Parameters that change the DBSCAN clusters (everything else only filters, merges, fits and draws them).
_CLUSTER_PARAMS = ("channel", "threshold", "z_min_m", "z_max_m", "eps_m", "min_samples", "x_scale")


def grid_search(
    samples: Sequence[tuple[object, np.ndarray]],
    grid: Mapping[str, Iterable],
    base: Mapping[str, object] | None = None,
    progress: bool = False,
) -> list[tuple[dict, float]]:
    """Score every combination of ``grid`` values by the mean conf F1 (with offset) over ``samples``.

    Args:
        samples: (points, label) pairs; points as ``HeuristicDetector.detect`` takes them, label the (144, 150)
            uint8 K-Lane label (or its (144, 144) grid).
        grid: parameter name -> candidate values (names of ``HeuristicParams``).
        base: fixed parameters applied to every combination.
        progress: show a tqdm bar (CLI/bench use only).

    Returns:
        (params, mean conf F1 in [0, 1]) for every combination, best first.
    """
    from klane.eval import metrics
    from klane.geometry import labels

    if not samples:
        raise ValueError("grid_search needs at least one (points, label) sample")
    names = list(grid)
    combos = list(itertools.product(*(list(grid[n]) for n in names)))
    truth = [labels.grid_of(lab) != BACKGROUND for _, lab in samples]
    results = []
    iterator = combos
    if progress:
        from tqdm import tqdm

        iterator = tqdm(combos, desc="heuristic grid search", unit="combo")
    # Steps 1-2 (threshold, z band, DBSCAN) depend on a few parameters only: cluster once per frame and setting.
    cache: dict[tuple, list] = {}
    for values in iterator:
        params = {**(base or {}), **dict(zip(names, values))}
        detector = HeuristicDetector(**params)
        key = tuple(getattr(detector.params, n) for n in _CLUSTER_PARAMS)
        if key not in cache:
            cache.clear()  # combos vary the last names fastest: keep one clustering setting in memory
            cache[key] = [detector.cluster(detector.candidates(points)) for points, _ in samples]
        scores = []
        for clusters, conf_label in zip(cache[key], truth):
            pred = detector.detect_clusters(clusters).conf > 0.5
            scores.append(metrics.frame_f1(conf_label.astype(np.uint8), pred.astype(np.uint8), kind="conf"))
        results.append((params, float(np.mean(scores))))
        log.debug("grid_search %s -> %.4f", params, results[-1][1])
    results.sort(key=lambda r: -r[1])
    return results
