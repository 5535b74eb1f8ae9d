"""Run a function on N gloo ranks (torch.multiprocessing, the torchrun environment set in each process), collect
what each returns. The functions live here so the spawned processes can import them."""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _entry(rank: int, world: int, fn_name: str, out: str, args: tuple) -> None:
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1")
    torch.set_num_threads(1)
    result = globals()[fn_name](rank, *args)
    Path(out, f"rank{rank}.json").write_text(json.dumps(result))
    if _CRASHED:  # a crashed run's objects are never torn down (see train_two_ranks): end as a killed rank would
        os._exit(0)


# The exceptions of runs cut by a simulated crash, kept alive: freeing one tears down that run's process group,
# whose C++ destructor can wait for a collective that the peer rank never joined (seen: a rank hung there). A
# relaunch after a real crash runs in new processes and never frees them either.
_CRASHED: list = []


def run_ranks(fn_name: str, world: int, out: Path, *args) -> list:
    """``fn_name(rank, *args)`` on ``world`` processes; their JSON results in rank order."""
    out.mkdir(parents=True, exist_ok=True)
    mp.spawn(_entry, args=(world, fn_name, str(out), args), nprocs=world, join=True)
    return [json.loads((out / f"rank{r}.json").read_text()) for r in range(world)]


def echo_net() -> torch.nn.Module:
    """A seeded TinyNet whose conf echoes the fake frames' lane channel (plus their noise): scores between 0 and
    100 that differ from frame to frame, so an equality of results says something."""
    import train_fakes

    class EchoNet(train_fakes.TinyNet):
        def forward(self, batch):
            out = super().forward(batch)
            x = batch["proj"]
            conf = torch.sigmoid(6.0 * (x[:, 1] - 0.45) + 8.0 * x[:, 0])  # (B, 144, 144)
            return {"conf": conf, "cls_logits": out["cls_logits"]}

    torch.manual_seed(0)
    return EchoNet()


def _scores(result) -> dict:
    return {"total": result.total, "conditions": result.conditions, "per_frame": result.per_frame}


def sharded_evaluate(rank: int, port: int, n: int, batch: int) -> dict:
    """``evaluate`` of a seeded TinyNet on ``n`` fake frames, sharded over the ranks (a group made here)."""
    import train_fakes

    from klane.inference import inference_net
    from klane.train.distributed import DistInfo, mean_over_ranks
    from klane.train.validate import evaluate, validation_loader

    os.environ["MASTER_PORT"] = str(port)
    dist.init_process_group("gloo", rank=rank, world_size=int(os.environ["WORLD_SIZE"]))
    info = DistInfo(rank=rank, world_size=dist.get_world_size())
    net = inference_net(echo_net(), torch.device("cpu"))
    ds = train_fakes.make_dataset("test", n=n)
    loader = validation_loader(ds, batch, 0, info)
    shard = sorted(i for b in loader for i in b["index"].tolist())
    mean = mean_over_ranks(info, torch.tensor([float(rank), 2.0 * rank])).tolist()
    result = evaluate(net, loader, torch.device("cpu"), "fp32", info)
    dist.destroy_process_group()
    return {"shard": shard, "mean": mean, **_scores(result)}


def train_two_ranks(rank: int, ports: list[int], work: str, n_val: int) -> dict:
    """Train the tiny preset with validation on every rank (default --out), record each rank's per-step losses;
    then the same run cut by a crash at step 4 and resumed."""
    import train_fakes

    from klane.config import apply_overrides, load_preset
    from klane.train import resume, train
    from klane.train.trainer import Trainer

    os.chdir(work)
    here = Path(train_fakes.__file__).parent
    losses: list[float] = []
    real_setup = Trainer._setup

    def setup(self):
        real_setup(self)
        inner = self.loss

        def recorded(out, label):
            total, parts = inner(out, label)
            losses.append(float(total.detach()))  # test only: a host read-back per step
            return total, parts

        self.loss = recorded

    Trainer._setup = setup
    stamp = time.strftime
    time.strftime = lambda fmt, *a: f"rank{rank}-clock"  # each rank's clock would name its own folder
    cfg = apply_overrides(
        load_preset(str(here / "tiny_preset.py")),
        [
            "train.val_every=1",
            f"data.source_args={{'n': 12, 'val_n': {n_val}}}",
            "train.log_every=1",
            "train.dist_timeout_s=120.0",
        ],
    )
    os.environ["MASTER_PORT"] = str(ports[0])
    result = train(cfg, plugins=("train_fakes",))  # no run folder given: runs/<name>-<rank 0's time> on both ranks
    time.strftime = stamp
    after = dist.is_initialized()
    first = list(losses)
    # the same run, cut by a crash in the data pipeline after 4 steps on both ranks, then resumed
    os.environ["MASTER_PORT"] = str(ports[1])
    crashed = False
    try:
        with train_fakes.crash_after(9, split="train"):
            train(cfg, "cut", plugins=("train_fakes",))
    except RuntimeError as exc:
        crashed = "simulated crash" in str(exc)
        _CRASHED.append(exc)
    # The group is gone with the crash: rank 1 waits (on a file) until rank 0's last checkpoint write has ended,
    # as a relaunch after a crash would.
    done = Path("cut-written")
    if rank == 0:
        done.write_text("")
    deadline = time.monotonic() + 120
    while not done.exists():
        assert time.monotonic() < deadline, f"rank {rank}: rank 0 wrote no {done} in 120 s"
        time.sleep(0.05)
    os.environ["MASTER_PORT"] = str(ports[2])
    resume("cut", plugins=("train_fakes",))
    return {
        "run_dir": str(result.run_dir),
        "best_f1": result.best_f1,
        "history": result.history,
        "losses": first,
        "group_left": not after,
        "crashed": crashed,
    }
