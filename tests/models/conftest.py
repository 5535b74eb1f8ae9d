"""Model tests run torch single-threaded: their tensors are tiny, and on a shared 2-core machine OpenMP worker
threads spinning against other processes made them ~30x slower than one thread."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
