"""Dataset statistics of a K-Lane tree: frames per split, sequence, condition, occlusion level and lane count.

Only the index is used (folder listings and the small text files), never a point cloud, so a 15k-frame tree takes
seconds. ``dataset_stats(index)`` returns a JSON-ready dict and ``render_stats_table`` prints it as Markdown;
klane.vis.stats draws the charts.

Keys of the dict:
  root, num_frames;
  splits: {"train", "test", "unlabelled"} -> frames;
  sequences: seq -> {"train", "test", "unlabelled", "total", "description": [words]};
  sequence_conditions: each word of the sequences' description.txt -> frames of those sequences (all splits);
  conditions: each condition word of description_frames_test.txt, plus "normal" -> test frames;
  occlusion: "occ0".."occ6" -> test frames;
  lanes: number of lanes (as a string) -> test frames (from description_frames_test.txt);
  files: kind of file ("pc", "label", ...) -> frames that have it;
  review: each review state (unlabelled, labelled, reviewed, needs-fix; klane.io.review) -> frames, and per
    sequence in sequences[seq]["review"]; review_problems: review files that could not be read (their frames count
    as labelled).
"""

from __future__ import annotations

from collections import Counter

from klane import constants as C
from klane.constants import FILE_KINDS, SPLITS
from klane.io import review as RV


def dataset_stats(index) -> dict:
    """Counts over a klane.io.DatasetIndex (see the module docstring for the keys)."""
    frames = list(index.frames)
    splits = Counter(rec.split for rec in frames)
    sequences: dict[str, dict] = {}
    for seq in index.sequences:
        sequences[seq] = {s: 0 for s in SPLITS} | {"total": 0, "description": list(index.description(seq))}
    for rec in frames:
        # A test label without any raw file has no sequence: count it under "(none)".
        entry = sequences.setdefault(rec.seq or "(none)", {s: 0 for s in SPLITS} | {"total": 0, "description": []})
        entry[rec.split] = entry.get(rec.split, 0) + 1
        entry["total"] += 1
    seq_words = Counter()
    for entry in sequences.values():
        for word in entry["description"]:
            seq_words[word] += entry["total"]
    test = [rec for rec in frames if rec.split == "test"]
    conditions = Counter()
    occlusion = Counter()
    lanes = Counter()
    for rec in test:
        words = set(rec.conditions)
        conditions.update(words)
        if "normal" in C.condition_groups(words):
            conditions["normal"] += 1
        occlusion.update(w for w in words if w in C.OCC_CONDITIONS)
        if rec.num_lanes is not None:
            lanes[str(rec.num_lanes)] += 1
    files = Counter(kind for rec in frames for kind in FILE_KINDS if rec.has(kind))
    review, review_problems = _review_states(index.root, frames, sequences)
    return {
        "root": str(index.root),
        "num_frames": len(frames),
        "splits": {s: splits.get(s, 0) for s in SPLITS},
        "sequences": sequences,
        "sequence_conditions": _ordered(seq_words, C.TIME_CONDITIONS + C.ROAD_CONDITIONS),
        "conditions": _ordered(conditions, C.CONDITION_WORDS[:7] + ("normal",), skip=C.OCC_CONDITIONS),
        "occlusion": {w: occlusion.get(w, 0) for w in C.OCC_CONDITIONS},
        "lanes": dict(sorted(lanes.items(), key=lambda kv: int(kv[0]))),
        "files": {k: files.get(k, 0) for k in FILE_KINDS},
        "review": review,
        "review_problems": review_problems,
    }


def _review_states(root, frames: list, sequences: dict) -> tuple[dict[str, int], list[str]]:
    """Frames per review state, overall and into each sequence's entry (``sequences[seq]["review"]``)."""
    by_seq: dict[str, dict] = {}
    for rec in frames:
        by_seq.setdefault(rec.seq, {})[rec.ts] = rec.paths.get("label")
    total, problems = Counter(), []
    for seq, labels in by_seq.items():
        plain = {ts: "unlabelled" if p is None else "labelled" for ts, p in labels.items()}
        if not seq:
            states = plain
        else:
            try:
                states = RV.sequence_states(root, seq, labels)
            except ValueError as exc:
                problems.append(str(exc).splitlines()[0])
                states = plain
        counts = Counter(states.values())
        sequences[seq or "(none)"]["review"] = {s: counts.get(s, 0) for s in RV.STATES}
        total.update(counts)
    for entry in sequences.values():
        entry.setdefault("review", {s: 0 for s in RV.STATES})
    return {s: total.get(s, 0) for s in RV.STATES}, problems


def _ordered(counts: Counter, order: tuple[str, ...], skip: tuple[str, ...] = ()) -> dict[str, int]:
    """Known words in ``order`` (zeros included), then any other word alphabetically."""
    out = {w: counts.get(w, 0) for w in order}
    out.update({w: counts[w] for w in sorted(counts) if w not in out and w not in skip})
    return out


def render_stats_table(stats: dict) -> str:
    """Markdown tables of the counts."""
    n_test = stats["splits"]["test"]
    lines = [f"# Dataset statistics: {stats['root']}", "", f"{stats['num_frames']} frames", ""]
    lines += _table("split", stats["splits"], stats["num_frames"])
    lines += ["", "| sequence | description | train | test | unlabelled | total |", "|---|---|---|---|---|---|"]
    for seq, e in stats["sequences"].items():
        desc = ",".join(e["description"])
        lines.append(f"| {seq} | {desc} | {e['train']} | {e['test']} | {e['unlabelled']} | {e['total']} |")
    lines += [""] + _table("sequence condition (all frames)", stats["sequence_conditions"], stats["num_frames"])
    lines += [""] + _table("test condition", stats["conditions"], n_test)
    lines += [""] + _table("occlusion (test)", stats["occlusion"], n_test)
    lines += [""] + _table("lanes (test)", stats["lanes"], n_test)
    lines += [""] + _table("file present", stats["files"], stats["num_frames"])
    lines += [""] + _table("review state", stats["review"], stats["num_frames"])
    lines += ["", "| sequence | " + " | ".join(stats["review"]) + " |", "|---" * (len(stats["review"]) + 1) + "|"]
    for seq, e in stats["sequences"].items():
        lines.append(f"| {seq} | " + " | ".join(str(n) for n in e["review"].values()) + " |")
    lines += [f"- review file not read: {p}" for p in stats["review_problems"]]
    return "\n".join(lines) + "\n"


def _table(title: str, counts: dict[str, int], total: int) -> list[str]:
    rows = [f"| {title} | frames | % |", "|---|---|---|"]
    for key, n in counts.items():
        rows.append(f"| {key} | {n} | {100.0 * n / total:.1f} |" if total else f"| {key} | {n} | - |")
    return rows
