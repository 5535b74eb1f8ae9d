"""The API reference (tools/api_docs.py, run by .ci/run) builds from the docstrings without a warning, covers the
public modules, and names no file that is not in the repository."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(importlib.util.find_spec("pdoc") is None, reason="pdoc is in the dev extra")


def _tool():
    spec = importlib.util.spec_from_file_location("api_docs", REPO / "tools" / "api_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_the_reference_builds_without_warnings(tmp_path):
    tool = _tool()
    assert tool.build(tmp_path / "api") == []
    pages = {p.relative_to(tmp_path / "api").as_posix() for p in (tmp_path / "api").rglob("*.html")}
    for module in tool.MODULES:
        assert module.replace(".", "/") + ".html" in pages, module
    text = " ".join(p.read_text() for p in (tmp_path / "api").rglob("*.html"))
    assert "read_pcd" in text and "frame_f1" in text and "HeuristicDetector" in text
    for stale in ("shared/compat", "shared/spec", "klane-format.md", "issue 11"):
        assert stale not in text, stale
    for name in set(re.findall(r"docs/[\w-]+\.md", text)):  # docstrings point to pages that exist
        assert (REPO / name).is_file(), name


@pytest.mark.slow
def test_a_warning_fails_the_build(tmp_path, capsys):
    tool = _tool()
    problems = tool.build(tmp_path / "api", modules=("klane.labels", "klane.no_such_module"))
    assert problems and any("no_such_module" in p for p in problems)
    assert "python3 tools/api_docs.py" in (REPO / ".ci" / "run").read_text()  # CI builds it
