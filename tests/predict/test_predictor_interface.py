"""The one Predictor interface: run_split brings frames to ``predict_batch`` through the predictor's declared
``feed`` in batches, in order, with ``warm_up`` on the first batch; worker processes give the same predictions;
a Prediction says explicitly whether its cls is the logits' class ids."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from klane.eval.evaluate import score_frame
from klane.io import FrameRecord
from klane.io.prediction import Prediction, class_ids
from klane.predict.predictor import Predictor
from klane.predict.split import run_split


class _Index:
    """The two things run_split reads of a DatasetIndex."""

    def __init__(self, n: int):
        self.root = Path("tree")
        self.records = [FrameRecord(seq="seq_1", ts=f"{i:015d}", split="train", paths={}) for i in range(n)]

    def split(self, split: str) -> list[FrameRecord]:
        return list(self.records)


class Stamp(Predictor):
    """A frame's prediction holds its own number in one cell; records the batches it was given."""

    name = "stamp"

    def __init__(self):
        super().__init__()
        self.batches: list[list[int]] = []
        self.warmed: list[tuple[list[int], int]] = []

    def has_input(self, record) -> bool:
        return True

    def loader(self, record) -> int:
        return int(record.ts)

    def warm_up(self, batch, iterations) -> None:
        self.warmed.append((list(batch), iterations))

    def predict_batch(self, batch: list[int]) -> list[Prediction]:
        self.batches.append(list(batch))
        out = []
        for n in batch:
            cls = np.full((144, 144), 255, np.uint8)
            cls[n % 144, 0] = n % 6
            out.append(Prediction(np.zeros((144, 144), np.float32), cls))
        return out


def test_run_split_feeds_batches_in_order_and_warms_up_on_the_first(tmp_path):
    predictor = Stamp()
    run = run_split(predictor, _Index(5), "train", tmp_path / "out", score=False, batch_size=2, warmup=3)
    assert predictor.batches == [[0, 1], [2, 3], [4]]
    assert predictor.warmed == [([0, 1], 3)]  # untimed, once, on the first batch
    assert run.predicted == [f"{i:015d}" for i in range(5)]
    assert sorted(p.stem for p in (tmp_path / "out").glob("*.npz")) == run.predicted


@pytest.mark.slow  # ~0.3-1 s: two worker processes
def test_worker_processes_give_the_same_predictions_in_order(tmp_path):
    here = run_split(Stamp(), _Index(7), "train", tmp_path / "a", score=False, batch_size=3)
    there = run_split(Stamp(), _Index(7), "train", tmp_path / "b", score=False, batch_size=3, workers=2)
    assert here.predicted == there.predicted and len(here.predicted) == 7
    for ts in here.predicted:
        assert (tmp_path / "a" / f"{ts}.npz").read_bytes() == (tmp_path / "b" / f"{ts}.npz").read_bytes()


def test_a_prediction_says_whether_cls_is_the_logits_ids():
    label = np.full((144, 150), 255, np.uint8)
    label[:, 20] = 1
    conf = np.zeros((144, 144), np.float32)
    conf[:, 20] = 0.9
    logits = np.zeros((7, 144, 144), np.float32)
    logits[6] = 1.0  # background everywhere ...
    logits[1, :, 20] = 5.0  # ... but lane 1 on the label's column
    argmax = class_ids(logits)
    other = np.where(argmax == 255, 255, 2).astype(np.uint8)  # ids that are not the logits' argmax
    # Not flagged: the logits are decoded (lane 1, right), whatever cls says.
    assert score_frame(label, Prediction(conf, other, logits))["conf_cls_idx"] == 1.0
    # Flagged: cls is taken as the logits' ids without decoding them again (lane 2 there, wrong).
    assert score_frame(label, Prediction(conf, other, logits, cls_from_logits=True))["conf_cls_idx"] == 0.0
    assert score_frame(label, Prediction(conf, argmax, logits, cls_from_logits=True))["conf_cls_idx"] == 1.0
    with pytest.raises(ValueError, match="needs cls_logits"):
        Prediction(conf, argmax, None, cls_from_logits=True)
    assert set(Prediction(conf, argmax)) == {"conf", "cls"}  # readable as the mapping of a prediction file
    assert Prediction(conf, argmax, logits)["cls_logits"] is logits
