"""Figures quoted in README.md and docs/*.md come from the benches' own output (docs/figures.json, written by
bench/figures.py), not from typing: every number marked ``<!-- fig:NAME -->`` must be the text figures.json holds."""

from __future__ import annotations

import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARKED = re.compile(r"([0-9][0-9.,]*)<!-- fig:(\w+) -->")
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def marked_figures() -> list[tuple[str, str, str]]:
    """(file, quoted text, figure name) of every marked figure."""
    return [(p.name, m.group(1), m.group(2)) for p in DOCS for m in MARKED.finditer(p.read_text(encoding="utf-8"))]


def test_every_marked_figure_is_the_benches_text():
    figures = json.loads((ROOT / "docs/figures.json").read_text())
    marked = marked_figures()
    assert {name for _, _, name in marked} >= {"quickstart_tree_mb", "demo_conf_f1", "demo_cls_f1", "networks"}
    wrong = [
        (f, text, name, figures.get(name, {}).get("text"))
        for f, text, name in marked
        if figures.get(name, {}).get("text") != text
    ]
    assert not wrong, f"quoted figures that are not docs/figures.json's (file, quoted, name, figures.json): {wrong}"
    assert all(entry["source"] for entry in figures.values())


def test_a_typed_figure_fails(tmp_path):
    """The check itself catches a figure typed over (the README's old 202 MB)."""
    doc = tmp_path / "README.md"
    doc.write_text("about 202<!-- fig:quickstart_tree_mb --> MB\n")
    figures = json.loads((ROOT / "docs/figures.json").read_text())
    found = [(m.group(1), m.group(2)) for m in MARKED.finditer(doc.read_text())]
    assert found == [("202", "quickstart_tree_mb")] and figures["quickstart_tree_mb"]["text"] != "202"


def test_the_network_count_is_the_codes():
    from klane.models import names

    figures = json.loads((ROOT / "docs/figures.json").read_text())
    assert figures["networks"]["value"] == len(names())


def test_no_stale_figure_is_left_unmarked():
    """The figures the issue found drifting are not quoted bare any more."""
    text = "\n".join(p.read_text(encoding="utf-8") for p in DOCS)
    assert "202 MB" not in text and "all 84 networks" not in text
    assert "reaches 69.9 conf F1" not in text and "eval runs the fused model with bf16" not in text


def test_synth_sensor_help_says_what_klane_check_does():
    """klane check validates a vlp-32 tree against its sensor file and passes (tests/sim: the vlp-32 tree passes
    check); the help said check flags it."""
    import argparse

    from klane.commands import synth

    parser = argparse.ArgumentParser()
    synth.add_arguments(parser)
    text = next(a.help for a in parser._actions if "--sensor" in a.option_strings)
    assert "flags" not in text and "passes" in text


def test_figures_demo_records_the_totals_and_the_networks_lanes(tmp_path, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_figures", ROOT / "bench/figures.py")
    figures = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(figures)
    monkeypatch.setattr(figures, "FIGURES", tmp_path / "figures.json")
    lanes = {"f1": 31.6159, "precision": 34.48, "recall": 29.19, "lateral_near_m": 1.4707, "lateral_far_m": 2.4562}
    (tmp_path / "metrics.json").write_text(
        json.dumps({"total": {"conf": 64.71, "cls": 47.94}, "lanes": {"total": lanes}})
    )
    figures.demo(tmp_path)
    data = json.loads((tmp_path / "figures.json").read_text())
    got = {name: entry["text"] for name, entry in data.items()}
    assert got == {
        "demo_conf_f1": "64.7",
        "demo_cls_f1": "47.9",
        "demo_lane_f1": "31.6",
        "demo_lane_precision": "34.5",
        "demo_lane_recall": "29.2",
        "demo_lateral_near_m": "1.47",
        "demo_lateral_far_m": "2.46",
    }
