"""DistributedDataParallel on CPU: `torchrun --nproc_per_node 2 -m klane train` (gloo), only rank 0 writes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


@pytest.mark.slow
def test_two_process_cpu_training(tmp_path):
    run = tmp_path / "ddp"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), str(REPO / "src")]), OMP_NUM_THREADS="1")
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        "29533",
        "-m",
        "klane",
        "train",
        "--config",
        str(HERE / "tiny_preset.py"),
        "--out",
        str(run),
        "--no-progress",
        "--plugin",
        "train_fakes",
        "--set",
        "train.epochs=2",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    state = torch.load(run / "last.pt", weights_only=True)
    # 12 frames, 2 ranks, batch 2 per rank: 3 steps per epoch on each rank
    assert state["world_size"] == 2 and state["step"] == 6 and state["epoch"] == 2
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines] == list(range(1, 7)), "only rank 0 logs, once per step"
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "last.pt", "metrics.jsonl", "run.json"]
    assert all(torch.isfinite(v).all() for v in state["model"].values())


@pytest.fixture
def _ranks_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))  # the spawned ranks import ddp_ranks and train_fakes (sys.path travels)


@pytest.mark.slow
@pytest.mark.parametrize("n, batch", [(5, 2), (7, 1)])
def test_sharded_validation_equals_the_single_process_score(tmp_path, _ranks_on_path, n, batch):
    """An uneven split over 2 gloo ranks: the DistributedSampler's padding frame is scored once, and the gathered
    result is the single-process one exactly (totals, every condition group, every frame)."""
    import ddp_ranks
    import train_fakes

    from klane.inference import inference_net
    from klane.train.validate import evaluate, validation_loader

    ranks = ddp_ranks.run_ranks("sharded_evaluate", 2, tmp_path, ddp_ranks.free_port(), n, batch)
    assert sorted(ranks[0]["shard"] + ranks[1]["shard"]) != list(range(n))  # the sampler did pad: n is odd
    assert set(ranks[0]["shard"]) | set(ranks[1]["shard"]) == set(range(n))
    net = inference_net(ddp_ranks.echo_net(), torch.device("cpu"))
    alone = evaluate(net, validation_loader(train_fakes.make_dataset("test", n=n), batch), torch.device("cpu"))
    for rank in ranks:
        assert rank["total"] == alone.total and rank["conditions"] == alone.conditions
        assert rank["per_frame"] == alone.per_frame and list(rank["per_frame"]) == list(alone.per_frame)
        assert rank["mean"] == [0.5, 1.0]  # mean_over_ranks of (r, 2r)
    assert 0 < alone.total["conf"] < 100 and len({x["conf"] for x in alone.per_frame.values()}) > 1


@pytest.mark.slow
def test_two_rank_training_agrees_on_scores_folder_and_losses_and_resumes_exactly(tmp_path, _ranks_on_path):
    """2 gloo ranks, validation every epoch on 5 frames: one default run folder for both ranks, the same scores and
    best F1 on every rank (the single-process score of the final weights), logged losses averaged over the ranks,
    the process group left at the end; a run crashed at step 4 resumes to the same weights."""
    import ddp_ranks
    import train_fakes

    from klane.train.validate import headline, validate

    work = tmp_path / "work"
    work.mkdir()
    ports = [ddp_ranks.free_port() for _ in range(3)]
    ranks = ddp_ranks.run_ranks("train_two_ranks", 2, tmp_path / "out", ports, str(work), 5)
    a, b = ranks
    assert a["run_dir"] == b["run_dir"] == "runs/tiny-rank0-clock"
    run = work / a["run_dir"]
    assert a["history"] == b["history"] and a["best_f1"] == b["best_f1"] and len(a["history"]) == 2
    assert a["group_left"] and b["group_left"] and a["crashed"] and b["crashed"]
    state = torch.load(run / "last.pt", weights_only=True)
    assert state["world_size"] == 2 and len(state["rng_ranks"]) == 2
    model = train_fakes.TinyNet()
    model.load_state_dict(state["model"])
    single = headline(validate(model, train_fakes.make_dataset("test", n=5), torch.device("cpu")))
    assert a["history"][-1]["conf_f1"] == single["conf_f1"] and a["history"][-1]["cls_f1"] == single["cls_f1"]
    assert single["conf_f1"] > 0  # a score that says something
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    logged = [x["loss"] for x in lines if "loss" in x]
    assert len(logged) == len(a["losses"]) == len(b["losses"]) == 6
    assert a["losses"] != b["losses"]  # the ranks see different frames
    assert logged == pytest.approx([(x + y) / 2 for x, y in zip(a["losses"], b["losses"])], rel=1e-6)
    cut = torch.load(work / "cut" / "last.pt", weights_only=True)
    assert cut["step"] == 6 and all(torch.equal(cut["model"][k], state["model"][k]) for k in state["model"])
