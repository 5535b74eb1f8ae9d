"""A network called the way a newcomer first calls it: one frame without its batch axis, numpy arrays (what
klane.bev.project and klane.bev.pillarize return), a numpy label for the loss. It either works (the same outputs as
the batched tensor call) or says in one line what it takes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from klane.models import build, dummy_batch
from klane.models.losses import lane_loss, loss_for
from tests.models.test_models import GRID, fake_label, small_overrides

NAMES = ["proj14-gfc-t1", "pillars-gfc-t1", "proj14-rnf-s8", "proj28-gfc-t1-rowref"]


def _model(name: str):
    torch.manual_seed(0)
    return build(name, **small_overrides(name)).eval()


@pytest.mark.parametrize("name", NAMES)
def test_one_unbatched_numpy_frame_gives_the_batched_outputs(name):
    model = _model(name)
    batch = dummy_batch(model, 1, seed=3)  # tensors with B = 1
    frame = {key: value[0].numpy() for key, value in batch.items()}  # one frame, numpy, no batch axis
    if "pillar_indices" in frame:
        frame["pillar_indices"] = frame["pillar_indices"].astype(np.int32)  # as klane.bev.pillarize gives them
        frame["pillars"] = frame["pillars"].astype(np.float64)  # a float64 array is cast to the network's dtype
    with torch.no_grad():
        want = model(batch)
        got = model(frame)
        fused = model.fuse()(frame)
    for key in want:
        assert got[key].shape == want[key].shape and got[key].shape[0] == 1, key
        torch.testing.assert_close(got[key], want[key], msg=key)
    torch.testing.assert_close(fused["conf"], want["conf"], atol=1e-3, rtol=1e-3)


def test_a_numpy_label_and_an_unbatched_label_train():
    model = _model("proj14-gfc-t1")
    out = model(dummy_batch(model, 1, seed=1))
    label = fake_label(1)
    want, _ = lane_loss(out, label)
    for given in (label.numpy(), label[0], label[0].numpy()):
        got, _ = lane_loss(out, given)
        torch.testing.assert_close(got, want)
    rowref = _model("proj28-gfc-t1-rowref").train()
    out = rowref(dummy_batch(rowref, 1, seed=1))
    loss = loss_for(rowref)
    torch.testing.assert_close(loss(out, label[0].numpy())[0], loss(out, label)[0])


@pytest.mark.parametrize(
    ("given", "words"),
    [
        (np.zeros((3, 8 * GRID, 8 * GRID), np.float32), ["takes a dict", "'proj'", "klane.bev.project"]),
        ({"proj": [[0.0]]}, ["batch['proj']", "list", "numpy array"]),
        ({"proj": np.zeros((3, 10, 10), np.float32)}, ["(3, 10, 10)", f"(3, {8 * GRID}, {8 * GRID}) for one frame"]),
        ({"pillars": np.zeros((5, 32, 7))}, ["batch['proj']"]),
    ],
)
def test_anything_else_gets_one_line_saying_what_it_takes(given, words):
    model = _model("proj14-gfc-t1")
    with pytest.raises((TypeError, ValueError, KeyError)) as info:
        model(given)
    message = str(info.value.args[0])
    assert "\n" not in message
    for word in words:
        assert word in message, message


def test_pillar_shapes_are_named_as_given():
    model = _model("pillars-gfc-t1")
    with pytest.raises(ValueError) as info:
        model({"pillars": np.zeros((5, 32, 7)), "pillar_indices": np.zeros((4, 3), np.int32)})
    message = str(info.value)
    assert "(5, 32, 7)" in message and "(4, 3)" in message and "for one frame" in message and "\n" not in message
    with pytest.raises(TypeError, match="pillars"):
        model(torch.zeros(1, 5, 32, 7))
