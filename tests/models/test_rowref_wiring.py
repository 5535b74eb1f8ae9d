"""The RowRef network in the tools around it: the packed lane tokens (frames never see each other), explain hooks
on the lane-correlation block, ONNX export checked with onnxruntime, the `klane models` table."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from klane.cli import main
from klane.compat import load_official
from klane.explain import capture as explain
from klane.explain.pictures import render_lane_attention
from klane.export.checked import OnnxMismatchError, check_onnx, export_onnx_checked
from klane.export.onnx import ROW_OUTPUTS, onnx_bytes
from klane.models import build, dummy_batch
from tests.models.test_rowref import NAME, SMALL, G, _fmap, shaped_official_state, small


@pytest.fixture(scope="module")
def model():
    return load_official(shaped_official_state(seed=4), NAME, **SMALL).eval()


def _ext_prob(exists: list[list[int]], rows: int = G) -> torch.Tensor:
    """(B, 6, G, 2) stage-1 existence probabilities: P(lane) 0.9 for the listed lanes of each frame, 0.1 else."""
    p = torch.full((len(exists), 6, rows), 0.1)
    for b, lanes in enumerate(exists):
        p[b, lanes] = 0.9
    return torch.stack([p, 1 - p], -1)


def test_packed_tokens_keep_frames_apart(model):
    """refine over a batch whose frames have different lanes (none in one) equals refine frame by frame: the packed
    sequence's mask keeps each frame's lanes among themselves, as the published per-frame loop."""
    head = model.head
    fmap = _fmap(4, seed=3)
    lanes = [[1, 3], [], [0, 1, 2, 3, 4, 5], [5]]
    ext = _ext_prob(lanes)
    cols = torch.randint(0, G, (4, 6, G), generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        batched, exists = head.refine(fmap, ext, cols)
        alone = [head.refine(fmap[i : i + 1], ext[i : i + 1], cols[i : i + 1])[0] for i in range(4)]
    assert [torch.nonzero(e).flatten().tolist() for e in exists] == lanes
    for i in range(4):
        torch.testing.assert_close(batched[i : i + 1], alone[i], rtol=1e-5, atol=1e-6)
    assert torch.equal(batched[1], fmap[1])  # no lane: the map is left alone
    assert not torch.equal(batched[3], fmap[3])


def test_capture_lane_attention(model):
    batch = dummy_batch(model, 2, seed=1)
    with torch.no_grad():
        before = model(batch)
        raw = model.head(model.backbone(model.encode(batch)))
    exp = explain.capture(model, batch, query=(5, 5))
    assert torch.equal(torch.from_numpy(exp.conf), before["conf"][0])
    assert not any(m._forward_hooks for m in model.modules())
    exists = raw["exists"][0].numpy()
    assert np.array_equal(exp.lane_exists, exists) and exists.any() and not exists.all()  # lane 4 never exists
    assert len(exp.lane_attention) == 1 and exp.lane_attention[0].shape == (SMALL["head"]["heads"], 6, 6)
    a = exp.lane_attention[0]
    on = np.flatnonzero(exists)
    np.testing.assert_allclose(a[:, on][:, :, on].sum(-1), 1.0, atol=1e-5)  # a softmax over the frame's lanes
    assert (a[:, ~exists] == 0).all() and (a[:, :, ~exists] == 0).all()
    rgb = render_lane_attention(exp)
    assert rgb.dtype == np.uint8 and rgb.ndim == 3 and min(rgb.shape[:2]) > 100
    grid = build(
        "pillars-gfc-t1",
        grid_size=16,
        encoder={"out_channels": 4},
        backbone={"hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32, "c_out": 8},
    ).eval()
    no_lanes = explain.capture(grid, dummy_batch(grid, 1))
    assert no_lanes.lane_attention == [] and no_lanes.lane_exists is None
    with pytest.raises(ValueError, match="row-wise"):
        render_lane_attention(no_lanes)


@pytest.mark.slow  # ~2.5 s
def test_onnx_gives_the_rowref_outputs_and_the_check_can_fail(model, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    fused = model.fuse()
    out = tmp_path / "rowref.onnx"
    path, check = export_onnx_checked(fused, out)
    assert path == out and check.checked and check.boundary == 0 and check.cells == G * G
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [o.name for o in session.get_outputs()] == list(ROW_OUTPUTS)
    nothing = load_official(shaped_official_state(seed=4), NAME, **SMALL).eval()
    with torch.no_grad():
        for i in range(6):  # no lane exists in any frame: zero lane tokens through the graph
            nothing.head.stage1.ext[i][2].bias.copy_(torch.tensor([-9.0, 9.0]))
    for net, batch in ((fused, dummy_batch(model, 3, seed=7)), (nothing.fuse(), dummy_batch(model, 2, seed=8))):
        with torch.no_grad():
            ref = net(batch)
        got = dict(
            zip(
                ROW_OUTPUTS,
                ort.InferenceSession(onnx_bytes(net), providers=["CPUExecutionProvider"]).run(
                    None, {"proj": batch["proj"].numpy()}
                ),
            )
        )
        for key in ("conf", "cls_logits"):
            assert np.array_equal(got[key], ref[key].numpy()), key
        for key in ("row_ext", "row_cls"):
            np.testing.assert_allclose(got[key], ref[key].numpy(), rtol=1e-4, atol=1e-6)
    # A graph that is not this network's: the check names the cells and nothing is written.
    torch.manual_seed(1)
    other = build(NAME, **small(faithful=False)).eval().fuse()
    with pytest.raises(OnnxMismatchError, match="differs from torch's at .* cells"):
        check_onnx(onnx_bytes(other), fused)
    with pytest.raises(FileExistsError):
        export_onnx_checked(fused, out)


def test_models_table_aligns_rowref_names(capsys):
    assert main(["models", "proj28-gfc-t3", "pillars-gfc-m5-rowref", "proj14-rnf-s8"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4 and lines[2].startswith("pillars-gfc-m5-rowref pillars")
    columns = {line.index(" proj ") if " proj " in line else line.index(" pillars ") for line in lines[1:]}
    assert len(columns) == 1 and lines[0].index("input") == columns.pop() + 1
    assert len({len(line) for line in lines}) == 1  # right-aligned numbers end in one column


@pytest.mark.slow  # ~0.9 s
def test_bf16_autocast_forward_and_backward():
    """What klane eval and train run on CUDA (bf16 autocast), here on the CPU: the lane Transformer's bf16 output is
    written back into the map at the map's dtype."""
    from klane.models.losses import row_loss
    from tests.models.test_rowref import fake_row_label

    torch.manual_seed(0)
    net = build(NAME, **small(faithful=False))
    batch = dummy_batch(net, 2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, _ = row_loss({k: v.float() for k, v in net(batch).items()}, fake_row_label(2))
    loss.backward()
    assert torch.isfinite(loss) and net.head.to_token.weight.grad is not None
    net.eval()
    for module in (net, net.fuse()):
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            out = module(batch)
        assert set(out["conf"].float().unique().tolist()) <= {0.0, 1.0}


def test_the_head_forward_has_no_data_dependent_op(model):
    """No host sync in the RowRef forward: a masked attention over every lane instead of nonzero() packing of the
    existing ones (same numbers: tests/models/test_rowref.py), so nothing waits for the device mid-forward."""
    from torch.overrides import TorchFunctionMode

    called: list[str] = []

    class Spy(TorchFunctionMode):
        def __torch_function__(self, func, types, args=(), kwargs=None):
            called.append(getattr(func, "__name__", str(func)))
            return func(*args, **(kwargs or {}))

    with torch.no_grad(), Spy():
        raw = model.head(_fmap(2, seed=5))
    assert raw["exists"].any() and not raw["exists"].all()  # absent and existing lanes in the batch
    assert "scatter_" in called  # the spy sees the head's ops
    assert not {"nonzero", "item", "tolist", "__bool__", "masked_select", "unique", "argwhere"} & set(called)
