"""Predict and explain tests run torch single-threaded: the tensors are tiny and OpenMP spinning on a shared box costs more."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _single_thread():
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
