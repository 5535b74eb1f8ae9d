"""klane.io.stats on an in-memory index (and klane.vis.stats charts): every count equals a direct count, charts are real PNGs."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from klane.io import FrameRecord as _Rec
from klane.io.stats import dataset_stats, render_stats_table
from klane.vis.stats import write_stats_charts


class _Index:
    def __init__(self, frames, descriptions):
        self.root = "/data/fake"
        self.frames = frames
        self.sequences = list(descriptions)
        self._desc = descriptions

    def description(self, seq):
        return self._desc[seq]


def _make_index(rng: np.random.Generator, n: int = 300) -> _Index:
    descriptions = {"seq_1": ["urban", "daylight"], "seq_2": ["highway", "night"], "seq_3": ["urban", "night"]}
    frames = []
    for i in range(n):
        seq = f"seq_{rng.integers(1, 4)}"
        split = str(rng.choice(["train", "test", "unlabelled"], p=[0.45, 0.45, 0.1]))
        conditions, lanes = (), None
        if split == "test":
            shape = [w for w in ("lightcurve", "curve", "merging") if rng.random() < 0.2]
            conditions = tuple(descriptions[seq][::-1] + shape + [f"occ{rng.integers(0, 7)}"])
            lanes = int(rng.integers(1, 6))
        paths = {k: f"/x/{k}" for k in ("pc", "label", "frontal_img") if rng.random() < 0.9}
        frames.append(_Rec(seq, f"{i:015d}", split, conditions, lanes, paths))
    return _Index(frames, descriptions)


def test_counts_equal_a_direct_count(rng):
    index = _make_index(rng)
    stats = dataset_stats(index)
    frames = index.frames
    test = [f for f in frames if f.split == "test"]
    assert stats["num_frames"] == len(frames)
    for split in ("train", "test", "unlabelled"):
        assert stats["splits"][split] == sum(f.split == split for f in frames)
    for seq in index.sequences:
        assert stats["sequences"][seq]["total"] == sum(f.seq == seq for f in frames)
        assert stats["sequences"][seq]["test"] == sum(f.seq == seq and f.split == "test" for f in frames)
    assert stats["sequence_conditions"]["night"] == sum(f.seq in ("seq_2", "seq_3") for f in frames)
    assert stats["sequence_conditions"]["urban"] == sum(f.seq in ("seq_1", "seq_3") for f in frames)
    for word in ("daylight", "night", "urban", "highway", "lightcurve", "curve", "merging"):
        assert stats["conditions"][word] == sum(word in f.conditions for f in test), word
    normal = sum(not {"lightcurve", "curve", "merging"} & set(f.conditions) for f in test)
    assert stats["conditions"]["normal"] == normal
    for k in range(7):
        assert stats["occlusion"][f"occ{k}"] == sum(f"occ{k}" in f.conditions for f in test)
    assert sum(stats["occlusion"].values()) == len(test)
    for lanes, count in stats["lanes"].items():
        assert count == sum(f.num_lanes == int(lanes) for f in test)
    assert sum(stats["lanes"].values()) == len(test)
    assert stats["files"]["pc"] == sum("pc" in f.paths for f in frames)
    assert stats["files"]["bev_tensor"] == 0


def test_table_lists_every_count(rng):
    stats = dataset_stats(_make_index(rng))
    table = render_stats_table(stats)
    assert f"| test | {stats['splits']['test']} |" in table
    assert f"| occ3 | {stats['occlusion']['occ3']} |" in table
    assert "| seq_2 | highway,night |" in table


@pytest.mark.slow  # ~0.9 s
def test_empty_index_does_not_crash(tmp_path):
    stats = dataset_stats(_Index([], {}))
    assert stats["num_frames"] == 0 and stats["lanes"] == {}
    render_stats_table(stats)
    assert len(write_stats_charts(stats, tmp_path)) == 8


@pytest.mark.slow  # ~1.1 s
def test_charts_are_pngs(rng, tmp_path):
    stats = dataset_stats(_make_index(rng, 60))
    paths = write_stats_charts(stats, tmp_path / "charts")
    names = sorted(p.name for p in paths)
    assert names == sorted(
        ["stats_overview.png"]
        + [f"stats_{n}.png" for n in ("split", "time", "road", "shape", "occlusion", "lanes", "sequences")]
    )
    for p in paths:
        with Image.open(p) as img:
            assert img.format == "PNG" and img.width > 200 and img.height > 200
    with pytest.raises(FileExistsError):
        write_stats_charts(stats, tmp_path / "charts", overwrite=False)


def test_test_label_without_raw_files_counts_under_none():
    frames = [_Rec("seq_1", "000000000000001", "train"), _Rec("", "000000000000002", "test", ("occ0",), 2)]
    stats = dataset_stats(_Index(frames, {"seq_1": ["urban", "daylight"]}))
    assert stats["sequences"]["(none)"]["test"] == 1 and stats["sequences"]["seq_1"]["total"] == 1
    assert stats["splits"]["test"] == 1 and stats["occlusion"]["occ0"] == 1
    assert "| (none) |" in render_stats_table(stats)


def test_shape_chart_shows_the_tables_shares_and_count_axes_have_whole_ticks(rng):
    """A frame may carry two shape words: the chart's shares are of the test frames, as in the table (a pie of the
    words' shares said 75 / 25 % where the table said 100 / 33.3 %), and a count axis never ticks 0.5 frames."""
    from matplotlib.figure import Figure

    from klane.vis import stats as vstats

    ax = Figure().subplots()
    vstats._draw(ax, "bar", "Lane shape (test; a frame may have two)", {"normal": 3, "lightcurve": 1}, total=3)
    labels = [t.get_text() for t in ax.texts]
    assert labels == ["3\n100.0%", "1\n33.3%"]
    ticks = ax.yaxis.get_major_locator()()
    assert len(ticks) >= 2 and all(float(t).is_integer() for t in ticks)
    table = render_stats_table(dataset_stats(_make_index(rng)))
    assert "| test condition | frames | % |" in table
