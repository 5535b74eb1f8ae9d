"""`klane stats` on a tree written with the klane.io writers: counts equal a direct count of the files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from klane import io as kio
from klane.cli import main
from klane.io import DatasetIndex
from klane.io.stats import dataset_stats

DESCRIPTIONS = {"seq_1": ["urban", "daylight"], "seq_2": ["highway", "night"], "seq_3": ["urban", "night"]}


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """Frames with empty placeholder raw files (stats never opens them), real labels and description files."""
    root = tmp_path_factory.mktemp("klane")
    rng = np.random.default_rng(7)
    label = np.full((144, 150), 255, np.uint8)
    label[:, 144:] = np.arange(6)
    descs = []
    for s, (seq, words) in enumerate(DESCRIPTIONS.items(), start=1):
        kio.write_description(root / "train" / seq / "description.txt", words)
        for k in range(12 + 3 * s):
            ts = f"{s:06d}{k:09d}"
            split = str(rng.choice(["train", "test", "unlabelled"], p=[0.4, 0.5, 0.1]))
            paths = kio.frame_paths(root, seq, ts, split)
            for kind in ("pc", "bev_tensor", "frontal_img"):
                if rng.random() < 0.9:
                    paths[kind].parent.mkdir(parents=True, exist_ok=True)
                    paths[kind].write_bytes(b"")
            if not any(paths[k].exists() for k in ("pc", "bev_tensor", "frontal_img")):
                paths["pc"].write_bytes(b"")
            if split != "unlabelled":
                kio.write_label(paths["label"], label)
            if split == "test":
                conds = [*words, *(w for w in ("curve", "merging") if rng.random() < 0.3), f"occ{rng.integers(0, 7)}"]
                descs.append(kio.TestDescription(ts, int(rng.integers(2, 6)), tuple(conds)))
    kio.write_test_descriptions(root / "description_frames_test.txt", descs)
    return root, {d.ts: d for d in descs}


def test_counts_equal_a_direct_count(tree):
    root, descs = tree
    stats = dataset_stats(DatasetIndex(root))
    test_labels = {p.name[len("bev_tensor_label_") : -len(".pickle")] for p in (root / "test").glob("*.pickle")}
    train_labels = {p.stem[len("bev_tensor_label_") :] for p in root.glob("train/seq_*/bev_tensor_label/*.pickle")}
    raw = {
        p.stem.split("_")[-1] for kind in ("pc", "bev_tensor", "frontal_img") for p in root.glob(f"train/*/{kind}/*")
    }
    assert stats["splits"]["test"] == len(test_labels)
    assert stats["splits"]["train"] == len(train_labels)
    assert stats["splits"]["unlabelled"] == len(raw - test_labels - train_labels)
    assert stats["num_frames"] == len(raw | test_labels | train_labels)
    assert stats["files"]["pc"] == len(list(root.glob("train/*/pc/*.pcd")))
    assert stats["files"]["frontal_img"] == len(list(root.glob("train/*/frontal_img/*.jpg")))
    for seq, words in DESCRIPTIONS.items():
        files = (root / "train" / seq).glob("*/*")
        on_disk = {p.stem.split("_")[-1] for p in files if p.suffix in (".pcd", ".jpg", ".pickle")}
        assert stats["sequences"][seq]["total"] == len(on_disk)
        assert stats["sequences"][seq]["description"] == words
    for word in ("urban", "highway", "daylight", "night", "curve", "merging"):
        assert stats["conditions"][word] == sum(word in d.conditions for d in descs.values())
    for k in range(7):
        assert stats["occlusion"][f"occ{k}"] == sum(f"occ{k}" in d.conditions for d in descs.values())
    for n in range(2, 6):
        assert stats["lanes"].get(str(n), 0) == sum(d.num_lanes == n for d in descs.values())


@pytest.mark.slow  # ~1.0 s
def test_cli_table_json_and_charts(tree, tmp_path, capsys):
    root, _ = tree
    assert main(["stats", str(root), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(json.dumps(dataset_stats(DatasetIndex(root))))
    assert main(["stats", str(root)]) == 0
    assert f"| test | {printed['splits']['test']} |" in capsys.readouterr().out
    out = tmp_path / "stats"
    assert main(["stats", str(root), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    # with --out the table goes to stats.md and the terminal gets one line (no table, no matplotlib log lines)
    assert captured.out.strip().splitlines() == [captured.out.strip()] and "wrote stats.json" in captured.out
    assert "|" not in captured.out and "matplotlib" not in captured.err
    assert json.loads((out / "stats.json").read_text()) == printed
    assert (out / "stats.md").read_text().startswith("# Dataset statistics")
    assert f"| test | {printed['splits']['test']} |" in (out / "stats.md").read_text()
    assert len(list(out.glob("stats_*.png"))) == 8
    assert main(["stats", str(tmp_path / "missing")]) == 2
