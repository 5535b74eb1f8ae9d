"""The ONNX check builds its test batch on the model's device (a CUDA model got a CPU batch before)."""

from __future__ import annotations

import sys
import types

import pytest
import torch

from klane.engine import export
from klane.models import build


class _Stop(Exception):
    pass


def test_onnx_check_batch_is_built_on_the_models_device(monkeypatch):
    model = build("pillars-gfc-t1", grid_size=16, encoder={"out_channels": 4},
                  backbone={"hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32, "c_out": 8}).to("meta")  # fmt: skip
    asked = []

    def fake_batch(net, frames, device=None, seed=0):
        asked.append(torch.device(device))
        raise _Stop

    monkeypatch.setattr(export, "dummy_batch", fake_batch)
    monkeypatch.setattr(export.importlib.util, "find_spec", lambda name: object())  # as if onnxruntime were there
    monkeypatch.setitem(sys.modules, "onnxruntime", types.ModuleType("onnxruntime"))
    with pytest.raises(_Stop):
        export.check_onnx(b"", model)
    assert asked == [torch.device("meta")]
