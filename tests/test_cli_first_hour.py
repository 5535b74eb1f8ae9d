"""What a newcomer met in the first hour with the command line, each the way a user runs
it: the heuristic's two timings, the evaluate table's row name and footer, stats --out printing one line and no
matplotlib log lines, `klane ... | head` without a traceback, `--set key=true`, eval --model heuristic without
--out, export --onnx without onnx, and the help texts of train and eval."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from klane.cli import build_parser, main
from klane.config import load_preset, preset_names, set_fields
from klane.errors import ConfigTypeError

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def fresh(tmp_path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _klane(*args: str, cwd: Path, **kwargs) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, "-m", "klane", *args], cwd=cwd, env=env, text=True, capture_output=True, check=False, **kwargs
    )


def _help(command: str) -> str:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return re.sub(r"\s+", " ", sub.choices[command].format_help())


@pytest.mark.slow  # ~1.2 s
def test_heuristic_reports_the_detector_and_the_whole_frame(sim_tree, fresh, capsys):
    assert main(["heuristic", "--data-root", str(sim_tree), "--out", "pred"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    detect, whole = (float(x) for x in re.findall(r"([\d.]+) ms a frame", line))
    assert "detector took" in line and "with reading the cloud and writing" in line, line
    assert whole >= detect > 0  # the whole frame includes the detector


def test_evaluate_names_the_row_after_the_predictions_and_explains_the_table(sim_tree, fresh, capsys):
    assert main(["heuristic", "--data-root", str(sim_tree), "--out", "pred-heuristic"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "--data-root", str(sim_tree), "--pred-dir", "pred-heuristic"]) == 0
    out = capsys.readouterr().out
    assert "| pred-heuristic |" in out and "| pred-heuristic (strict) |" in out and "ours" not in out
    footers = [line for line in out.splitlines() if line.startswith("Each cell is conf F1 / cls F1")]
    assert len(footers) == 1 and "strict" in footers[0] and "one cell" in footers[0]
    cells = out.index(footers[0])  # the per-cell tables' footer comes after them, and the lane table after it
    assert out.index("| pred-heuristic (strict) |") < cells < out.index("Lane F1")
    assert main(["evaluate", "--data-root", str(sim_tree), "--pred-dir", "pred-heuristic", "--name", "heuristic"]) == 0
    assert "| heuristic |" in capsys.readouterr().out


@pytest.mark.slow  # a fresh interpreter draws 8 charts (~4 s)
def test_stats_out_prints_one_line_and_no_matplotlib_logging(sim_tree, fresh):
    proc = _klane("stats", str(sim_tree), "--out", "st", cwd=fresh)
    assert proc.returncode == 0, proc.stderr
    assert len(proc.stdout.strip().splitlines()) == 1 and "wrote stats.json" in proc.stdout, proc.stdout
    assert "matplotlib" not in proc.stderr and "INFO" not in proc.stderr, proc.stderr
    assert (fresh / "st" / "stats.md").read_text().startswith("# Dataset statistics")


@pytest.mark.slow  # a fresh interpreter
def test_a_closed_pipe_ends_quietly(sim_tree, fresh):
    """`klane stats ROOT | head -1`: the reader leaves before klane has written; no BrokenPipeError traceback."""
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    shell = f"{sys.executable} -m klane stats {sim_tree} | head -1"
    proc = subprocess.run(
        ["bash", "-o", "pipefail", "-c", shell], cwd=fresh, env=env, text=True, capture_output=True, check=False
    )
    assert proc.stdout.startswith("# Dataset statistics")
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr


def test_a_closed_pipe_inside_main_returns_141(sim_tree, monkeypatch, capsys):
    class ClosedPipe:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    assert main(["stats", str(sim_tree)]) == 141
    assert capsys.readouterr().err == ""


def test_boolean_fields_take_true_and_false_in_any_case():
    cfg = load_preset("demo")
    for word, value in (("true", True), ("True", True), ("TRUE", True), ("false", False), ("False", False)):
        assert set_fields(cfg, [f"train.tensorboard={word}"]).train.tensorboard is value
    with pytest.raises(ConfigTypeError, match="train.tensorboard"):
        set_fields(cfg, ["train.tensorboard=yes"])
    assert set_fields(cfg, ["name=true"]).name == "true"  # a text field keeps the word


def test_eval_heuristic_needs_out_and_writes_nothing_here(sim_tree, fresh, capsys):
    assert main(["eval", "--model", "heuristic", "--data-root", str(sim_tree)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and len(err.strip().splitlines()) == 1
    assert list(fresh.iterdir()) == []
    assert main(["eval", "--model", "heuristic", "--data-root", str(sim_tree), "--out", "ev"]) == 0
    assert (fresh / "ev" / "metrics.json").is_file()


def test_export_onnx_without_onnx_names_the_extra(fresh, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "onnx", None)  # `import onnx` now fails as if it were not installed
    assert main(["export", "--ckpt", "missing.pt", "--onnx", "m.onnx"]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install 'klane[onnx]'" in err and "--opset" not in err and len(err.splitlines()) == 1, err
    assert not (fresh / "m.onnx").exists()


def test_help_texts():
    train = _help("train")
    for name in preset_names():
        assert name in train.replace("- ", "-"), name  # argparse wraps at hyphens
    assert "numbered backups" in train and "replaced)" not in train
    evaluate = _help("eval")
    for option in ("--split", "--batch-size", "--workers"):
        text = evaluate.split(f"{option} ")[-1].split(" --")[0]
        assert len(text.split()) > 3, (option, text)  # more than the metavar: a sentence


@pytest.mark.slow  # ~0.7 s
def test_version_is_the_release():
    import klane

    newest = re.search(r"^## (\S+) ", (REPO / "CHANGELOG.md").read_text(), re.MULTILINE).group(1)
    assert klane.__version__ == newest  # the release is the changelog's newest entry
    assert f"this is {newest};" in (REPO / "README.md").read_text()
    proc = subprocess.run(
        [sys.executable, "-m", "klane", "--version"],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONPATH": str(REPO / "src")},
    )
    assert proc.stdout.strip() == f"klane {klane.__version__}"
    pyproject = (REPO / "pyproject.toml").read_text()
    assert 'dynamic = ["version"]' in pyproject and 'version = {attr = "klane.__version__"}' in pyproject
    assert f"## {klane.__version__}" in (REPO / "CHANGELOG.md").read_text()
    assert "Apache License" in (REPO / "LICENSE").read_text() and "Version 2.0" in (REPO / "LICENSE").read_text()
