"""The label-only baselines (klane.eval.baselines): the same-drive nearest training label and the fixed prior."""

from __future__ import annotations

import numpy as np
import pytest

from klane import constants as C
from klane.eval.baselines import label_prediction, neighbour_predictions, prior_prediction, score_baselines
from klane.io import DatasetIndex, read_label


def test_neighbour_is_the_nearest_training_label_of_the_same_drive(sim_tree):
    index = DatasetIndex(sim_tree)
    train = [r for r in index.split("train") if r.has("label")]
    preds = neighbour_predictions(index)
    assert set(preds) == {r.ts for r in index.split("test")}
    for ts, pred in preds.items():
        seq = next(r.seq for r in index.split("test") if r.ts == ts)
        near = min((r for r in train if r.seq == seq), key=lambda r: abs(int(r.ts) - int(ts)))
        grid = read_label(near.paths["label"])[:, : C.GRID_COLS]
        assert np.array_equal(pred["cls"], grid)
        assert np.array_equal(pred["conf"] > 0.5, grid != C.BACKGROUND)


def test_prior_keeps_the_mean_number_of_lane_cells(sim_tree):
    index = DatasetIndex(sim_tree)
    labels = [read_label(r.paths["label"])[:, : C.GRID_COLS] for r in index.split("train")]
    mean_cells = np.mean([np.count_nonzero(g != C.BACKGROUND) for g in labels])
    prior = prior_prediction(index)
    assert abs(np.count_nonzero(prior["conf"]) - mean_cells) <= 1
    on = prior["conf"] > 0.5
    assert np.all(prior["cls"][on] < C.NUM_LANES) and np.all(prior["cls"][~on] == C.BACKGROUND)
    # a cell every training label marks is in the prior
    always = np.logical_and.reduce([g != C.BACKGROUND for g in labels])
    assert np.all(on[always])


def test_scores_show_what_the_interleaved_split_rewards(sim_tree):
    scores = score_baselines(DatasetIndex(sim_tree))
    assert scores["neighbour"].frames == len(DatasetIndex(sim_tree).split("test"))
    # one drive 0.1 s a frame: the neighbour's label is nearly the answer
    assert scores["neighbour"].total["conf"] > 80.0
    assert scores["neighbour"].total["conf"] > scores["prior"].total["conf"]


def test_label_prediction_scores_its_own_label_perfectly(sim_tree):
    from klane.eval.evaluate import score_frame

    rec = DatasetIndex(sim_tree).split("test")[0]
    label = read_label(rec.paths["label"])
    assert score_frame(label, label_prediction(label))["conf"] == pytest.approx(1.0)


def test_no_training_label_is_refused(sim_tree_copy):
    for path in sim_tree_copy.glob("train/*/bev_tensor_label/*"):
        path.unlink()
    index = DatasetIndex(sim_tree_copy, strict=False)
    with pytest.raises(ValueError, match="no labelled training frame"):
        neighbour_predictions(index)
    with pytest.raises(ValueError, match="no labelled training frame"):
        prior_prediction(index)
