"""klane.io.prediction: the one decode rule (conf > 0.5, argmax with background -> 255) and prediction files."""

from __future__ import annotations

import numpy as np
import pytest

from klane.io import prediction as P


def test_lane_cells_is_strictly_above_one_half():
    conf = np.array([[0.0, 0.4999, 0.5], [0.50001, 0.9, 1.0]], np.float32)
    assert P.lane_cells(conf).tolist() == [[False, False, False], [True, True, True]]


def test_class_ids_and_lane_ids():
    logits = np.zeros((2, 7, 144, 144), np.float32)
    logits[:, 6] = 1.0
    logits[0, 3, 10, 20] = 2.0
    logits[1, 0, 5, 5] = 2.0
    ids = P.class_ids(logits)  # a batch axis in front works too
    assert ids.shape == (2, 144, 144) and ids.dtype == np.uint8
    assert ids[0, 10, 20] == 3 and ids[1, 5, 5] == 0 and (ids == 255).sum() == 2 * 144 * 144 - 2
    conf = np.zeros((144, 144), np.float32)
    conf[10, 20] = 0.5  # exactly 0.5 is not a lane cell
    assert (P.lane_ids(conf, ids[0]) == 255).all()
    conf[10, 20] = 0.6
    assert P.lane_ids(conf, ids[0])[10, 20] == 3 and (P.lane_ids(conf, ids[0]) != 255).sum() == 1


def test_decode():
    conf = np.zeros((144, 144), np.float32)
    conf[1, 1] = 0.5  # not > 0.5
    conf[2, 2] = 0.51
    conf[3, 3] = 0.9
    logits = np.zeros((7, 144, 144), np.float32)
    logits[6] = 1.0  # background everywhere
    logits[4, 2, 2] = 5.0
    logits[1, 5, 5] = 5.0
    out = P.decode(conf, logits)
    assert np.argwhere(out["conf_pred"]).tolist() == [[2, 2], [3, 3]]
    assert out["cls_idx"][2, 2] == 4 and out["cls_idx"][5, 5] == 1 and out["cls_idx"][3, 3] == 255
    assert np.argwhere(out["conf_by_cls"]).tolist() == [[2, 2], [5, 5]]
    assert out["conf_cls_idx"][2, 2] == 4 and out["conf_cls_idx"][5, 5] == 255
    assert set(P.decode(conf)) == {"conf_pred"}


def test_prediction_round_trip_and_errors(tmp_path, rng):
    conf = rng.random((144, 144)).astype(np.float32)
    cls = np.full((144, 144), 255, np.uint8)
    cls[3, 4] = 5
    logits = rng.normal(size=(7, 144, 144)).astype(np.float32)
    path = P.write_prediction(tmp_path / "000001000000000.npz", conf, cls, logits)
    back = P.read_prediction(path)
    np.testing.assert_array_equal(back["conf"], conf)
    np.testing.assert_array_equal(back["cls"], cls)
    np.testing.assert_array_equal(back["cls_logits"], logits)
    assert "cls_logits" not in P.read_prediction(P.write_prediction(tmp_path / "b.npz", conf, cls))

    bad = tmp_path / "bad.npz"
    np.savez(bad, conf=conf[:100], cls=cls)
    with pytest.raises(ValueError, match=r"bad\.npz: conf is float32 \(100, 144\)"):
        P.read_prediction(bad)
    np.savez(bad, conf=conf.astype(np.float64), cls=cls.astype(np.int64))  # numpy's defaults, values that fit
    back = P.read_prediction(bad)
    assert back["conf"].dtype == np.float32 and back["cls"].dtype == np.uint8
    np.testing.assert_array_equal(back["conf"], conf) and np.testing.assert_array_equal(back["cls"], cls)
    near = conf.astype(np.float64)
    near[0, 0] = 0.5 + 1e-12  # a lane cell in float64, 0.5 (not a lane) in float32
    np.savez(bad, conf=near, cls=cls)
    with pytest.raises(ValueError, match=r"float64, and rounding it to float32 changes 1 decoded cells; cast it"):
        P.read_prediction(bad)
    np.savez(bad, conf=conf, cls=cls.astype(np.float64))
    with pytest.raises(ValueError, match=r"cls is float64 \(144, 144\), expected uint8 .*cls.astype\(np.uint8\)"):
        P.read_prediction(bad)
    np.savez(bad, conf=conf.astype(np.int64), cls=cls)
    with pytest.raises(ValueError, match=r"conf is int64 .*expected float32 .*conf.astype\(np.float32\)"):
        P.read_prediction(bad)
    np.savez(bad, conf=conf, cls=np.full((144, 144), 9, np.uint8))
    with pytest.raises(ValueError, match=r"bad\.npz: cls holds ids \[9\]"):
        P.read_prediction(bad)
    np.savez(bad, conf=conf * 2, cls=cls)
    with pytest.raises(ValueError, match="probabilities"):
        P.read_prediction(bad)
    np.savez(bad, conf=conf)
    with pytest.raises(ValueError, match="no 'cls'"):
        P.read_prediction(bad)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        P.read_prediction(tmp_path / "junk.npz")
    with pytest.raises(FileNotFoundError):
        P.read_prediction(tmp_path / "nope.npz")
    with pytest.raises(ValueError, match="cls holds ids"):
        P.write_prediction(tmp_path / "c.npz", conf, np.full((144, 144), 6, np.uint8))
