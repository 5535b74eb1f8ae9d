"""The documentation as a newcomer uses it.

- Every ```python block of README.md and docs/*.md (every file there, whoever adds it) runs as written, in a fresh
  folder that holds ./KLane made by `klane synth KLane --frames 8 --seed 0` (built once per session), each block in
  its own interpreter. A block that needs a download starts with `# needs: <file>` and says where to get it (a URL
  in its comments); those are skipped, but the marker must name a file the block uses.
- Every relative link of README.md and docs/*.md points to a file of the repository (and an anchor to a heading).
- The README keeps the set-up line and the test command that .ci/run calls, and names no path that is not there.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = sorted([REPO / "README.md", *(REPO / "docs").glob("*.md")])
BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.DOTALL | re.MULTILINE)
NEEDS = re.compile(r"^# needs: (?P<file>\S+)")
LINK = re.compile(r"(?<!!)\[[^\]]*\]\((?P<target>[^)\s]+)\)|!\[[^\]]*\]\((?P<image>[^)\s]+)\)")


def python_blocks() -> list[tuple[str, str]]:
    """(id "file:line", code) of every ```python block."""
    out = []
    for doc in DOCS:
        text = doc.read_text()
        for match in BLOCK.finditer(text):
            line = text.count("\n", 0, match.start()) + 1
            out.append((f"{doc.relative_to(REPO)}:{line}", match.group(1)))
    return out


BLOCKS = python_blocks()


def test_the_docs_have_python_blocks():
    assert len(BLOCKS) >= 5, [b for b, _ in BLOCKS]  # the extraction works on this repository's docs
    assert BLOCK.findall("```python\nprint(1)\n```\n") == ["print(1)\n"]


@pytest.fixture(scope="session")
def klane_tree(tmp_path_factory) -> Path:
    """./KLane of the docs: `klane synth KLane --frames 8 --seed 0`, run from a fresh folder as a user would
    (KLANE_DOCS_TREE names a tree made so, to reuse it)."""
    if os.environ.get("KLANE_DOCS_TREE"):
        return Path(os.environ["KLANE_DOCS_TREE"]).resolve()
    folder = tmp_path_factory.mktemp("docs-tree")
    proc = _run([sys.executable, "-m", "klane", "synth", "KLane", "--frames", "8", "--seed", "0"], folder)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return folder / "KLane"


def _run(argv: list[str], cwd: Path, timeout: int = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    return subprocess.run(argv, cwd=cwd, env=env, text=True, capture_output=True, timeout=timeout, check=False)


@pytest.mark.slow
@pytest.mark.parametrize("code", [c for _, c in BLOCKS], ids=[b for b, _ in BLOCKS])
def test_python_block_runs_as_written(code, klane_tree, tmp_path):
    needs = NEEDS.match(code)
    if needs:
        pytest.skip(f"needs {needs['file']} (a download)")
    os.symlink(klane_tree, tmp_path / "KLane")
    (tmp_path / "block.py").write_text(code)
    proc = _run([sys.executable, "block.py"], tmp_path)
    assert proc.returncode == 0, f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"


@pytest.mark.parametrize("code", [c for _, c in BLOCKS if NEEDS.match(c)], ids=[b for b, c in BLOCKS if NEEDS.match(c)])
def test_a_needs_marker_names_a_file_the_block_uses_and_where_to_get_it(code):
    name = NEEDS.match(code)["file"]
    assert re.fullmatch(r"[\w.+-]+\.\w+", name), f"# needs: {name!r} is not a file name"
    body = code.split("\n", 1)[1]
    assert name in body, f"the block never uses {name}"
    comments = " ".join(line for line in code.splitlines() if line.lstrip().startswith("#"))
    assert "https://" in comments, "say where to get it: a URL in the block's comments"


def _anchors(doc: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown file (lower case, punctuation dropped, spaces to hyphens)."""
    out = set()
    text = re.sub(
        r"^```.*?^```", "", doc.read_text(), flags=re.DOTALL | re.MULTILINE
    )  # a "# comment" in code is no heading
    for line in text.splitlines():
        if line.startswith("#"):
            title = line.lstrip("#").strip().lower()
            out.add(re.sub(r"\s", "-", re.sub(r"[^\w\s-]", "", title)))
    return out


def relative_links() -> list[tuple[Path, str]]:
    out = []
    for doc in DOCS:
        text = re.sub(r"^```.*?^```", "", doc.read_text(), flags=re.DOTALL | re.MULTILINE)  # not inside code blocks
        for match in LINK.finditer(text):
            target = match["target"] or match["image"]
            if not re.match(r"[a-z]+:", target):  # http:, https:, mailto:
                out.append((doc, target))
    return out


def test_every_relative_link_points_to_a_file():
    links = relative_links()
    assert links, "no relative links found"
    broken = []
    for doc, target in links:
        path, _, anchor = target.partition("#")
        file = (doc.parent / path).resolve() if path else doc
        if not file.is_relative_to(REPO) or not file.exists():
            broken.append(f"{doc.relative_to(REPO)}: {target}")
        elif anchor and file.suffix == ".md" and anchor not in _anchors(file):
            broken.append(f"{doc.relative_to(REPO)}: {target} (no such heading)")
    assert not broken, broken


def test_the_link_check_can_fail(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("[a](missing.md) ![b](img/none.png) [c](https://example.org) `[d](code.md)`\n")
    found = [m["target"] or m["image"] for m in LINK.finditer(doc.read_text())]
    assert found[:3] == ["missing.md", "img/none.png", "https://example.org"]


def test_the_readme_keeps_its_commands_and_names_only_real_paths():
    readme = (REPO / "README.md").read_text()
    ci = (REPO / ".ci" / "run").read_text()
    test_command = re.search(r"# The README's test command:\n(.+)\n", ci).group(1).strip()
    assert f"\n{test_command}\n" in readme, test_command
    assert "\npip install '.[dev]'\n" in readme
    assert len(readme.splitlines()) <= 220
    for doc in DOCS:
        text = doc.read_text()
        for stale in ("shared/", "klane-format.md", "issue 11", "sim-facts"):  # the specs beside the checkout
            assert stale not in text, f"{doc.relative_to(REPO)} names {stale!r}, which is not in the repository"
    # backticked repository paths (src/..., bench/..., tests/..., docs/...) exist
    for doc in DOCS:
        for path in re.findall(r"`((?:src|bench|tests|docs|tools)/[\w./-]+)`", doc.read_text()):
            assert (REPO / path.rstrip("/")).exists() or shutil.which(path), f"{doc.relative_to(REPO)}: {path}"
