"""The training input pipeline: frames/s per DataLoader worker and host bytes moved per frame, klane 0.2's path
beside today's, in one run; and the cold path (ASCII parse + projection + cache write) with 1 and 2 workers.

- "0.2": klane 0.2's loader, kept here: the version-1 ``.npz`` cache entry unpacked into the dense (3, 1152, 1152)
  float32 image on the host, stacked by a collate that makes one tensor (one shared-memory segment) per key;
- "dense": today's cache and collate (one buffer per batch), the image still dense (``data.sparse=False``);
- "sparse": today's default: the cache's non-zero indices and values through the loader, dense on the device.

    python bench/bench_loader.py --data-root KLane [--split train] [--batch 4] [--epochs 10] [--workers 0 1 2]

What one step consumes: one H100 takes about 240 frames/s of the proj28 networks, so one worker
that gives >= 400 frames/s keeps it fed. "densify" is the scatter into the dense batch on --device (the CPU here:
on a GPU it is a few microseconds).
"""

from __future__ import annotations

import argparse
import io
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from klane.data import LaneDataset, collate
from klane.data.batches import model_inputs
from klane.data.sparse import batch_bytes
from klane.io import read_label


class _V02(Dataset):
    """klane 0.2's cached items: a version-1 npz entry per frame (written here from ``ds``), read as 0.2 read it."""

    def __init__(self, ds: LaneDataset, folder: Path):
        self.records, self.files = ds.records, []
        for i, record in enumerate(ds.records):
            image = ds[i]["proj"]
            flat = image.reshape(-1)
            nz = np.flatnonzero(flat)
            out = {
                "source": np.asarray("stamp"),
                "proj__shape": np.asarray(image.shape, np.int64),
                "proj__dtype": np.asarray(str(image.dtype)),
                "proj__idx": nz.astype(np.int32),
                "proj__val": flat[nz],
            }
            buffer = io.BytesIO()
            np.savez(buffer, **out)
            self.files.append(folder / f"{record.ts}.proj.v1.npz")
            self.files[-1].write_bytes(buffer.getvalue())

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> dict:
        with np.load(self.files[i], allow_pickle=False) as data:
            str(data["source"])
            shape = tuple(int(s) for s in data["proj__shape"])
            flat = np.zeros(int(np.prod(shape)), dtype=np.dtype(str(data["proj__dtype"])))
            flat[data["proj__idx"]] = data["proj__val"]
        label = np.asarray(read_label(self.records[i].paths["label"]), dtype=np.uint8)
        return {"proj": flat.reshape(shape), "label": label, "index": i}


def _collate_v02(items: list[dict]) -> dict:
    """klane 0.2's collate: one tensor per key."""
    out = {}
    for key in items[0]:
        values = [item[key] for item in items]
        out[key] = torch.as_tensor(values) if key == "index" else torch.from_numpy(np.stack(values))
    return out


class _Repeat(Dataset):
    """``ds`` ``times`` over (one long pass: no epoch restarts in the timing), items keep their own index."""

    def __init__(self, ds, times: int):
        self.ds, self.times = ds, times

    def __len__(self) -> int:
        return len(self.ds) * self.times

    def __getitem__(self, i: int):
        return self.ds[i % len(self.ds)]


def _loader(ds, batch: int, workers: int, collate_fn=collate) -> DataLoader:
    return DataLoader(
        ds,
        batch_size=batch,
        shuffle=False,
        num_workers=workers,
        collate_fn=collate_fn,
        persistent_workers=workers > 0,
        generator=torch.Generator().manual_seed(0),
    )


def _rate(ds, batch: int, workers: int, epochs: int, collate_fn=collate) -> tuple[float, float]:
    """(frames/s of ``epochs`` passes over ``ds`` in one loader pass, after a warm-up of a few batches (workers
    started, files in the page cache); host bytes per frame of a batch)."""
    it = iter(_loader(_Repeat(ds, epochs + 1), batch, workers, collate_fn))
    warm = max(1, 2 * workers) + -(-len(ds) // batch)
    per_frame = 0.0
    for _ in range(warm):
        b = next(it)
        per_frame = batch_bytes(b) / len(b["index"])
    frames, start = 0, time.perf_counter()
    for b in it:
        frames += len(b["index"])
    return frames / (time.perf_counter() - start), per_frame


def _densify_ms(ds, batch: int, device: str, repeats: int = 5) -> float:
    b = collate([ds[i] for i in range(min(batch, len(ds)))])
    model_inputs(b, device)
    start = time.perf_counter()
    for _ in range(repeats):
        out = model_inputs(b, device)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
    del out
    return (time.perf_counter() - start) / repeats * 1e3


def _cold(root: str, split: str, batch: int, workers: int, frames: int | None) -> float:
    cache = Path(tempfile.mkdtemp(prefix="klane-bench-cold-"))
    try:
        ds = LaneDataset(root, split, "proj", cache_dir=cache, max_frames=frames, sparse=True)
        start = time.perf_counter()
        n = sum(len(b["index"]) for b in _loader(ds, batch, workers))
        return n / (time.perf_counter() - start)
    finally:
        shutil.rmtree(cache, ignore_errors=True)


def measure(
    root: str,
    split: str = "train",
    batch: int = 4,
    epochs: int = 40,
    workers=(0, 1, 2),
    cold_workers=(1, 2),
    max_frames: int | None = None,
    device: str = "cpu",
) -> dict:
    """Print and return the figures (see the module docstring)."""
    out: dict = {"warm": {}, "cold": {}}
    cache = Path(tempfile.mkdtemp(prefix="klane-bench-warm-"))
    try:
        dense = LaneDataset(root, split, "proj", cache_dir=cache, max_frames=max_frames)
        sparse = LaneDataset(root, split, "proj", cache_dir=cache, max_frames=max_frames, sparse=True)
        old = _V02(dense, cache)  # fills today's cache on the way (the cold path is timed below, on its own cache)
        print(f"{len(dense)} frames of {root}/{split}, batch {batch}, warm cache, {epochs} passes; frames/s:")
        print(f"{'workers':>8} {'0.2':>8} {'dense':>8} {'sparse':>8} {'sparse per worker':>18}")
        bytes_old = bytes_sparse = 0.0
        for w in workers:
            rate_o, bytes_old = _rate(old, batch, w, epochs, _collate_v02)
            rate_d, _ = _rate(dense, batch, w, epochs)
            rate_s, bytes_sparse = _rate(sparse, batch, w, epochs)
            out["warm"][w] = {"0.2": rate_o, "dense": rate_d, "sparse": rate_s}
            per = f"{rate_s / w:.0f}" if w else "(main thread)"
            print(f"{w:>8} {rate_o:>8.0f} {rate_d:>8.0f} {rate_s:>8.0f} {per:>18}")
        out["bytes"] = {"dense": bytes_old, "sparse": bytes_sparse}
        print(
            f"host bytes per frame: 0.2 / dense {bytes_old / 1e6:.2f} MB, sparse {bytes_sparse / 1e6:.3f} MB "
            f"({bytes_old / max(bytes_sparse, 1):.1f}x fewer)"
        )
        ms_s, ms_d = _densify_ms(sparse, batch, device), _densify_ms(dense, batch, device)
        print(f"densify a batch of {batch} on {device}: {ms_s:.1f} ms (dense path: {ms_d:.1f} ms to move it)")
        for w in cold_workers:
            rate = _cold(root, split, batch, w, max_frames)
            out["cold"][w] = rate
            print(
                f"cold path (ASCII parse + projection + cache write), {w} worker(s): {rate:.1f} frames/s "
                f"({1e3 * w / rate:.0f} ms a frame per worker)"
            )
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-root", required=True, help="a K-Lane tree (e.g. klane synth KLane --frames 8)")
    parser.add_argument("--split", default="train")
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--epochs", type=int, default=40, help="warm passes over the frames, timed in one loader pass")
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--cold-workers", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--max-frames", type=int, default=None)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the main process")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    measure(
        args.data_root,
        args.split,
        args.batch,
        args.epochs,
        args.workers,
        args.cold_workers,
        args.max_frames,
        args.device,
    )


if __name__ == "__main__":
    main()
