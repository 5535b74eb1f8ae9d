from __future__ import annotations

import shutil

import pytest

from tests.app.tree import build_tree


@pytest.fixture(scope="session")
def _tree_template(tmp_path_factory):
    return build_tree(tmp_path_factory.mktemp("klane_template") / "KLane")


@pytest.fixture
def tree(_tree_template, tmp_path):
    """A fresh copy of the small tree for each test (tests write into it)."""
    root = tmp_path / "KLane"
    shutil.copytree(_tree_template, root)
    return root
