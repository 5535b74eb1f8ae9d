"""Engine paths a GPU user relies on, on the CPU: the predictor's precision (fp32 by default, bf16 when asked,
klane 0.2's ``amp`` still accepted) and the ONNX check's test batch on the model's device."""

from __future__ import annotations

import sys
import types

import pytest
import torch

from klane.export import checked as export
from klane.models import build


class _Stop(Exception):
    pass


def test_onnx_check_batch_is_built_on_the_models_device(monkeypatch):
    model = build(
        "pillars-gfc-t1",
        grid_size=16,
        encoder={"out_channels": 4},
        backbone={"hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32, "c_out": 8},
    ).to("meta")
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


def test_predictor_precision_defaults_to_fp32_and_bf16_is_its_own_choice():
    from klane.models import dummy_batch
    from klane.models.runtime import forward
    from klane.predict.network import NetworkPredictor

    torch.manual_seed(0)
    model = build(
        "pillars-gfc-t1",
        grid_size=16,
        encoder={"out_channels": 4},
        backbone={"hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32, "c_out": 8},
    ).eval()
    batch = dummy_batch(model, 2, seed=3)
    fp32 = NetworkPredictor(model, device="cpu")
    bf16 = NetworkPredictor(model, device="cpu", precision="bf16")
    assert fp32.precision == "fp32" and bf16.precision == "bf16"
    ref = forward(model.fuse(), batch, "fp32")
    a, b = fp32.predict_batch(batch), bf16.predict_batch(batch)
    assert all(torch.equal(torch.from_numpy(p["conf"]), ref["conf"][i]) for i, p in enumerate(a))
    assert any(not (p["conf"] == q["conf"]).all() for p, q in zip(a, b))  # bf16 rounds the outputs
    assert NetworkPredictor(model, device="cpu", amp=True).precision == "fp32"  # klane 0.2: bf16 on CUDA only
    with pytest.raises(ValueError, match="fp8"):
        NetworkPredictor(model, device="cpu", precision="fp8")
