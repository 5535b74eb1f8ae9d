"""What a GPU cluster relies on, checked on the CPU: precision, devices from LOCAL_RANK, per-rank RNG of the visible
GPUs only, the process group's timeout, checkpoints written in the background, no per-step read-back."""

from __future__ import annotations

import json
import sys
import threading
from datetime import timedelta
from pathlib import Path

import pytest
import torch

from klane import cli
from klane.config import apply_overrides, config_from_dict, load_preset
from klane.models.losses import targets_from_label
from klane.models.runtime import (
    autocast,
    check_precision,
    forward,
    grad_scaler,
    pick_device,
    resolve_precision,
    set_tf32,
    tf32,
    to_channels_last,
)
from klane.train import distributed as kdist
from klane.train import resume, rng, train
from klane.train.checkpointing import CheckpointWriter, remove_stale_temps, snapshot
from klane.train.trainer import Trainer

HERE = Path(__file__).resolve().parent
PRESET = str(HERE / "tiny_preset.py")


@pytest.fixture(autouse=True)
def _fakes_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["model"]


# ---- precision -------------------------------------------------------------------------------------------------


def test_precisions_and_their_autocast():
    a, b = torch.randn(8, 8), torch.randn(8, 8)
    with autocast("cpu", "fp32"):
        assert (a @ b).dtype == torch.float32
    for name, dtype in (("bf16", torch.bfloat16), ("fp16", torch.float16)):
        with autocast("cpu", name):  # forced on the CPU: what a CUDA run does, here
            assert (a @ b).dtype == dtype
    assert resolve_precision("auto", torch.device("cpu")) == "fp32"
    assert resolve_precision("auto", torch.device("cuda", 0)) == "bf16"
    assert grad_scaler("cpu", "fp16").is_enabled() and not grad_scaler("cpu", "bf16").is_enabled()
    with pytest.raises(ValueError, match="--precision 'fp8': expected one of fp32, bf16, fp16"):
        check_precision("fp8")
    net = torch.nn.Linear(4, 4)
    out = forward(lambda x: {"y": net(x["x"])}, {"x": torch.randn(2, 4)}, "bf16")
    assert out["y"].dtype == torch.float32 and not out["y"].requires_grad  # float32 back, no autograd


def test_tf32_flags_and_channels_last_inputs():
    before = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    with tf32(True):
        assert torch.backends.cuda.matmul.allow_tf32 and torch.backends.cudnn.allow_tf32
        with tf32(False):
            assert not torch.backends.cuda.matmul.allow_tf32 and not torch.backends.cudnn.allow_tf32
        assert torch.backends.cuda.matmul.allow_tf32
    assert (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32) == before
    set_tf32(before[0])
    inputs = to_channels_last({"proj": torch.randn(2, 3, 8, 8), "pillar_indices": torch.zeros(2, 5, 3)})
    assert inputs["proj"].is_contiguous(memory_format=torch.channels_last)
    assert inputs["pillar_indices"].is_contiguous()


def test_old_configs_with_amp_load_as_a_precision():
    data = load_preset(PRESET).to_dict()
    del data["train"]["precision"]
    for amp, precision in ((True, "auto"), (False, "fp32")):
        data["train"]["amp"] = amp
        assert config_from_dict(data).train.precision == precision


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_mixed_precision_training_on_the_cpu_resumes_bit_for_bit(tmp_path, precision):
    """bf16 / fp16 autocast forced on the CPU; fp16 runs a GradScaler whose state is in the checkpoint."""
    cfg = apply_overrides(load_preset(PRESET), [f"train.precision={precision!r}", "train.epochs=1"])
    train(cfg, tmp_path / "full", plugins=("train_fakes",))
    state = torch.load(tmp_path / "full" / "last.pt", weights_only=True)
    assert ("scaler" in state) == (precision == "fp16")
    import train_fakes

    with train_fakes.crash_after(9), pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg, tmp_path / "cut", plugins=("train_fakes",))  # 4 batches of 2, then the 5th fails (last.pt of step 4)
    assert torch.load(tmp_path / "cut" / "last.pt", weights_only=True)["step"] == 4
    resume(tmp_path / "cut", plugins=("train_fakes",))
    full, cut = _weights(tmp_path / "full" / "last.pt"), _weights(tmp_path / "cut" / "last.pt")
    assert all(torch.equal(full[k], cut[k]) for k in full)
    assert all(torch.isfinite(v).all() for v in full.values())


# ---- devices, RNG, process group ---------------------------------------------------------------------------


def _fake_cuda(monkeypatch, visible: int) -> dict:
    calls: dict = {"set": []}
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: visible)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    monkeypatch.setattr(torch.cuda, "set_rng_state", lambda s, device="cuda": calls["set"].append((s, device)))
    monkeypatch.setattr(torch.cuda, "get_rng_state", lambda device="cuda": torch.tensor([torch.device(device).index]))
    return calls


def test_device_from_local_rank_only_when_that_many_gpus_are_visible(monkeypatch):
    _fake_cuda(monkeypatch, visible=8)
    assert pick_device("cuda", local_rank=3) == torch.device("cuda", 3)
    assert pick_device("auto", local_rank=3) == torch.device("cuda", 3)
    assert pick_device("cuda:5", local_rank=3) == torch.device("cuda", 5)  # an explicit index wins
    _fake_cuda(monkeypatch, visible=1)  # SLURM: every task sees its own single GPU
    assert pick_device("cuda", local_rank=3) == torch.device("cuda", 0)
    _fake_cuda(monkeypatch, visible=2)
    with pytest.raises(ValueError, match="LOCAL_RANK=3: this process sees 2 GPUs"):
        pick_device("cuda", local_rank=3)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert pick_device(None) == torch.device("cpu")
    with pytest.raises(ValueError, match="train.device cuda: this torch build has no CUDA device"):
        pick_device("cuda", option="train.device")


def test_rng_restores_only_the_gpu_of_this_rank(monkeypatch):
    calls = _fake_cuda(monkeypatch, visible=1)
    state = rng.rng_state(torch.device("cuda", 0))
    assert torch.equal(state["cuda"], torch.tensor([0]))  # this rank's GPU only, not every visible one
    rng.set_rng_state(state, torch.device("cuda", 0))
    assert calls["set"] == [(state["cuda"], torch.device("cuda", 0))]
    old = dict(state, cuda=[torch.tensor([10]), torch.tensor([11]), torch.tensor([12])])  # klane 0.2: every GPU
    calls["set"].clear()
    rng.set_rng_state(old, torch.device("cuda", 0))  # a host that sees one GPU of the three: no IndexError
    assert [int(s) for s, _ in calls["set"]] == [10]
    calls["set"].clear()
    rng.set_rng_state(old, torch.device("cuda", 2))  # a device this process does not see: nothing restored
    rng.set_rng_state(old, torch.device("cpu"))
    assert calls["set"] == []


def test_process_group_gets_the_timeout_and_is_destroyed_only_by_its_maker(monkeypatch):
    got = {}
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    monkeypatch.setattr(torch.distributed, "is_initialized", lambda: bool(got))
    monkeypatch.setattr(torch.distributed, "init_process_group", lambda **kw: got.update(kw))
    monkeypatch.setattr(torch.distributed, "destroy_process_group", lambda: got.update(destroyed=True))
    agent_store = torch.distributed.HashStore()  # the store torchrun's agent keeps for every restart
    monkeypatch.setattr(
        torch.distributed, "rendezvous", lambda url, rank, world_size, timeout: iter([(agent_store, rank, world_size)])
    )
    monkeypatch.setenv("TORCHELASTIC_RESTART_COUNT", "3")
    info, device = kdist.init_distributed("cpu", timeout_s=123.0)
    store = got.pop("store")
    assert got == {"backend": "gloo", "timeout": timedelta(seconds=123), "rank": 1, "world_size": 2}
    assert device == torch.device("cpu")
    store.set("key", "value")  # the group's keys live under this attempt's prefix in the agent's store
    assert agent_store.get("klane/attempt_3/key") == b"value"
    assert (info.rank, info.world_size, info.local_rank, info.owned) == (1, 2, 1, True)
    again, _ = kdist.init_distributed("cpu")  # a group someone else made
    assert not again.owned
    kdist.shutdown(again)
    assert "destroyed" not in got
    kdist.shutdown(info)
    assert got["destroyed"]
    with pytest.raises(ValueError, match="--dist-timeout 0"):
        monkeypatch.setattr(torch.distributed, "is_initialized", lambda: False)
        kdist.init_distributed("cpu", timeout_s=0)


@pytest.mark.slow
def test_cli_dist_timeout_and_precision(tmp_path, capsys):
    run = tmp_path / "run"
    assert (
        cli.main(
            [
                "train",
                "--config",
                PRESET,
                "--out",
                str(run),
                "--dist-timeout",
                "90",
                "--precision",
                "bf16",
                "--epochs",
                "1",
                "--plugin",
                "train_fakes",
            ]
        )
        == 0
    )
    saved = json.loads((run / "config.json").read_text())["train"]
    assert saved["dist_timeout_s"] == 90.0 and saved["precision"] == "bf16"
    assert cli.main(["train", "--config", PRESET, "--out", str(tmp_path / "r2"), "--dist-timeout", "0"]) == 2
    assert "--dist-timeout 0" in capsys.readouterr().err
    assert cli.main(["train", "--resume", str(run), "--precision", "fp32"]) == 2
    assert "--precision" in capsys.readouterr().err


# ---- checkpoints -------------------------------------------------------------------------------------------


def test_background_checkpoint_writes_a_snapshot_atomically(tmp_path, monkeypatch):
    weights = {"w": torch.zeros(4)}
    state = snapshot({"model": weights, "step": 3, "nested": [weights["w"], (weights["w"],)]})
    weights["w"] += 1  # training goes on while the file is written
    gate = threading.Event()
    import klane.train.checkpointing as ck

    real = ck.write_checkpoint
    monkeypatch.setattr(ck, "write_checkpoint", lambda *a, **k: (gate.wait(10), real(*a, **k)))
    writer = CheckpointWriter(background=True)
    writer.write(tmp_path / "last.pt", state)
    assert not (tmp_path / "last.pt").exists()  # still in flight: the training thread did not wait
    gate.set()
    writer.wait()
    back = torch.load(tmp_path / "last.pt", weights_only=True)
    assert torch.equal(back["model"]["w"], torch.zeros(4)) and back["step"] == 3
    monkeypatch.setattr(ck, "write_checkpoint", lambda *a, **k: (_ for _ in ()).throw(OSError("disk full")))
    writer.write(tmp_path / "best.pt", state)
    with pytest.raises(OSError, match="disk full"):
        writer.wait()  # the thread's error reaches the training thread
    (tmp_path / ".last.pt.abc12345.tmp").write_bytes(b"torn")
    (tmp_path / ".other.txt.abc.tmp").write_bytes(b"not ours")
    assert [p.name for p in remove_stale_temps(tmp_path, ["last.pt", "best.pt"])] == [".last.pt.abc12345.tmp"]
    assert (tmp_path / ".other.txt.abc.tmp").exists()


def test_losses_are_read_back_once_per_log_line(tmp_path, monkeypatch):
    reads = []
    real = Trainer._read_losses

    def counted(self):
        reads.append(self.step)
        return real(self)

    monkeypatch.setattr(Trainer, "_read_losses", counted)
    synced = []

    def spy(name, original):
        def call(t, *args):
            caller = sys._getframe(1).f_code.co_filename
            if "torch/optim" not in caller:  # Adam reads its own step counters, kept on the host by design
                synced.append(f"{name} from {caller}")
            return original(t, *args)

        return call

    for name in ("item", "tolist", "__float__"):  # the read-backs of loss values a step must not make
        monkeypatch.setattr(torch.Tensor, name, spy(name, getattr(torch.Tensor, name)))
    real_step = Trainer._train_step

    def step(self, batch):
        before = len(synced)
        real_step(self, batch)
        assert len(synced) == before, synced[before:]

    monkeypatch.setattr(Trainer, "_train_step", step)
    cfg = apply_overrides(load_preset(PRESET), ["train.log_every=4", "train.epochs=1"])
    train(cfg, tmp_path / "run", plugins=("train_fakes",))
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert reads == [4, 6] and [x["step"] for x in lines] == [4, 6]  # every 4 steps and at the epoch end
    assert all(x["loss"] > 0 for x in lines)


def test_label_ids_are_checked_on_the_host_and_never_synced_from_a_device():
    label = torch.full((1, 8, 14), 255, dtype=torch.uint8)
    label[0, :, 2] = 1
    conf, cls = targets_from_label(label, 8, torch.device("cpu"))
    assert conf.sum() == 8 and cls.dtype == torch.int64
    bad = label.clone()
    bad[0, 0, 0] = 9
    with pytest.raises(ValueError, match="outside 0..5"):
        targets_from_label(bad, 8)
    meta_conf, _ = targets_from_label(label.to("meta"), 8)  # a value read on the meta device would raise
    assert meta_conf.shape == (1, 8, 8)


@pytest.mark.slow
def test_persistent_workers_serve_every_epoch_the_same_batches(tmp_path):
    """One DataLoader for the whole run, its worker kept between epochs: the weights equal those of a run that
    loads in the main process (the batches of every epoch, and of a resumed epoch, are the same)."""
    base = apply_overrides(load_preset(PRESET), ["train.epochs=2", "train.log_every=3"])
    train(base, tmp_path / "main", plugins=("train_fakes",))
    kept = apply_overrides(base, ["data.workers=1", "data.persistent_workers=True"])
    result = train(kept, tmp_path / "worker", plugins=("train_fakes",))
    assert result.steps == 12
    a, b = _weights(tmp_path / "main" / "last.pt"), _weights(tmp_path / "worker" / "last.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
