"""Shared fixtures: seeded RNG, RNG state restored after every test, the session's K-Lane-Sim tree and the
``snapshot`` of folders that a refused or killed command must leave as they were."""

from __future__ import annotations

import hashlib
import random
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

# The suite keeps the compiled bytecode of klane and of its rewritten test modules (the gitignored __pycache__
# folders) even where PYTHONDONTWRITEBYTECODE is set: else every run compiles klane and rewrites ~3,000 asserts
# again (~8 s of a ~80 s suite on 2 cores).
sys.dont_write_bytecode = False


@pytest.fixture(autouse=True, scope="session")
def _private_user_cache(tmp_path_factory):
    """Training's input cache defaults to $XDG_CACHE_HOME/klane: keep the suite's out of the real user cache."""
    import os

    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(tmp_path_factory.mktemp("xdg-cache"))
    yield
    if old is None:
        os.environ.pop("XDG_CACHE_HOME", None)
    else:
        os.environ["XDG_CACHE_HOME"] = old


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(autouse=True)
def _restore_rng_state():
    py_state = random.getstate()
    np_state = np.random.get_state()
    yield
    random.setstate(py_state)
    np.random.set_state(np_state)


def take_snapshot(*roots: Path, relative: bool = False) -> dict[str, str]:
    """Every file under ``roots``: its path -> the sha256 of its bytes. Two equal snapshots: nothing was written,
    moved or deleted there (files only: an empty folder left behind does not count). ``relative``: paths relative
    to their root, in posix form (to compare two trees written at different places)."""
    return {
        (p.relative_to(root).as_posix() if relative else str(p)): hashlib.sha256(p.read_bytes()).hexdigest()
        for root in roots
        for p in sorted(Path(root).rglob("*"))
        if p.is_file() and not p.is_symlink()
    }


@pytest.fixture(scope="session")
def snapshot():
    """:func:`take_snapshot`, for tests: ``before = snapshot(root)`` ... ``assert snapshot(root) == before``."""
    return take_snapshot


@pytest.fixture(scope="session")
def sim_tree(tmp_path_factory) -> Path:
    """The session's K-Lane-Sim tree (6 frames, seed 0, preset "small", binary clouds, no camera), made once.

    Read it, never write into it (take :func:`sim_tree_copy` for that): at the end of the session a test fails if
    it changed."""
    from klane.sim import generate

    root = tmp_path_factory.mktemp("sim-tree") / "KLane"
    generate(root, frames=6, seed=0, preset="small", pcd_format="binary", camera=False)
    before = take_snapshot(root)
    yield root
    assert take_snapshot(root) == before, f"a test wrote into the shared read-only tree {root}"


@pytest.fixture
def sim_tree_copy(sim_tree, tmp_path) -> Path:
    """A private copy of :func:`sim_tree` that a test may change."""
    root = tmp_path / "KLane"
    shutil.copytree(sim_tree, root, symlinks=True)
    return root
