"""A rank restarted by torchrun's elastic agent joins a fresh process group: the agent keeps one TCP store for all
its restarts, so without a prefix of klane's own a restarted rank read the dead ranks' gloo addresses of the last
attempt and failed to connect (``Gloo connectFullMesh failed``), which made ``--max-restarts`` a coin toss.

The agent is played by this test (one store, two attempts); in the second attempt rank 0 starts late, so rank 1
finds only the first attempt's keys in the store unless the attempts are kept apart."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
WORKER = """
import os, time
import torch, torch.distributed as dist
from klane.train.distributed import init_distributed, shutdown
if os.environ["RANK"] == "0" and os.environ["TORCHELASTIC_RESTART_COUNT"] == "1":
    time.sleep(3)
info, _ = init_distributed("cpu", timeout_s=10)
t = torch.ones(1)
dist.all_reduce(t)
print("sum", int(t.item()), flush=True)
shutdown(info)
"""


@pytest.mark.slow  # ~8 s: two attempts of two gloo ranks
def test_a_restarted_attempt_does_not_read_the_last_attempts_addresses(tmp_path):
    import torch.distributed as dist

    store = dist.TCPStore("127.0.0.1", 0, 2, is_master=True, wait_for_workers=False)  # the agent's store
    worker = tmp_path / "worker.py"
    worker.write_text(WORKER)
    for attempt in ("0", "1"):
        env = dict(
            os.environ,
            PYTHONPATH=str(REPO / "src"),
            OMP_NUM_THREADS="1",
            MASTER_ADDR="127.0.0.1",
            MASTER_PORT=str(store.port),
            WORLD_SIZE="2",
            TORCHELASTIC_USE_AGENT_STORE="True",  # what torchrun's c10d rendezvous sets
            TORCHELASTIC_RESTART_COUNT=attempt,
        )
        procs = [
            subprocess.Popen(
                [sys.executable, str(worker)],
                env=dict(env, RANK=str(r), LOCAL_RANK=str(r)),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            for r in (0, 1)
        ]
        try:
            outs = [p.communicate(timeout=90)[0] for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait(timeout=30)
        assert [p.returncode for p in procs] == [0, 0], f"attempt {attempt}: " + "\n".join(o[-1500:] for o in outs)
        assert all("sum 2" in o for o in outs), outs
