"""The published devkit's two dataset loaders, restated from their behaviour (not their code) to run on a tree.

baseline/datasets/klane.py (training/evaluation, mode 'pillar') and baseline/datasets/avelane_vis.py
(visualisation) both list the five data folders of every sequence (bev_image, bev_image_label, bev_tensor,
frontal_img, pc) and fail on a missing one; read description.txt's first line split on "," (the last field
loses its last character); the visualisation loader also parses calib_seq.txt's floats before the trailing comma
and finds a test frame's sequence description by the number in "seq_N". A frame is a train label in
train/seq_*/bev_tensor_label/ or a test label in test/, whose sequence is found by its bev_tensor file. An item
is ``pickle.load(f, encoding='latin1')`` of the bev_tensor pair (squeezed) and of the label (split at column 144).
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np

DATA_TYPES = ("bev_image", "bev_image_label", "bev_tensor", "frontal_img", "pc")
TAILS = (".pickle", ".pickle", ".pickle", ".jpg", ".pcd")


def _ts(name: str) -> str:
    return name.split(".")[0].split("_")[-1]


def _description(seq_dir: Path) -> list[str]:
    with open(seq_dir / "description.txt") as f:
        words = f.readline().split(",")
    words[-1] = words[-1][:-1]
    return words


def _calib(seq_dir: Path) -> list[float]:
    with open(seq_dir / "calib_seq.txt") as f:
        return [float(v) for v in f.readline().split(",")[:-1]]


def data_infos(root: Path, split: str) -> list[dict]:
    """What both loaders' load_*_data_infos build: per frame, the label and the five data files (or None)."""
    train = Path(root) / "train"
    infos = []
    if split == "train":
        for seq in os.listdir(train):
            listed = [os.listdir(train / seq / t) for t in DATA_TYPES]
            desc, _ = _description(train / seq), _calib(train / seq)
            for name in sorted(os.listdir(train / seq / "bev_tensor_label")):
                ts = _ts(name)
                info = {"bev_tensor_label": train / seq / "bev_tensor_label" / name, "description": desc}
                for t, tail, names in zip(DATA_TYPES, TAILS, listed):
                    info[t] = train / seq / t / f"{t}_{ts}{tail}" if f"{t}_{ts}{tail}" in names else None
                infos.append(info)
        return infos
    with open(Path(root) / "description_frames_test.txt") as f:  # the training loader opens it, test/ empty or not
        frame_descs = {d[0]: d for d in (line.strip("\n").split(", ") for line in f)}
    stamps, seqs, descs = [], [], []
    listed: list[list[str]] = [[] for _ in DATA_TYPES]
    for seq in os.listdir(train):
        found = [_ts(n) for n in sorted(os.listdir(train / seq / "bev_tensor"))]
        stamps += found
        seqs += [seq] * len(found)
        descs.append(_description(train / seq))
        _calib(train / seq)
        for i, t in enumerate(DATA_TYPES):
            listed[i] += os.listdir(train / seq / t)
    for name in sorted(os.listdir(Path(root) / "test")):
        ts = _ts(name)
        seq = seqs[stamps.index(ts)]  # ValueError when the frame has no bev_tensor
        info = {"bev_tensor_label": Path(root) / "test" / name, "description": descs[int(seq.split("_")[-1]) - 1]}
        info["frame_description"] = frame_descs.get(ts)
        for t, tail, names in zip(DATA_TYPES, TAILS, listed):
            info[t] = train / seq / t / f"{t}_{ts}{tail}" if f"{t}_{ts}{tail}" in names else None
        infos.append(info)
    return infos


def load_item(info: dict) -> dict:
    """The 'pillar' item of both loaders."""
    with open(info["bev_tensor"], "rb") as f:
        tensor = pickle.load(f, encoding="latin1")  # the published loaders call; only on trees the tests wrote
    with open(info["bev_tensor_label"], "rb") as f:
        label = pickle.load(f, encoding="latin1")
    return {
        "pillars": np.squeeze(tensor[0], axis=0),
        "pillar_indices": np.squeeze(tensor[1], axis=0),
        "label": label[:, 0:144],
        "rowise_existence": label[:, 144:],
    }


def load_every_frame(root: Path, split: str) -> list[dict]:
    """Every item of ``split`` as both published loaders give it (raises where they would)."""
    items = []
    for info in data_infos(root, split):
        item = load_item(info)
        assert item["pillars"].shape == (20736, 32, 7) and item["label"].shape == (144, 144)
        items.append(item)
    return items
