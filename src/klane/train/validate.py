"""The one road from a network to scores (torchvision's ``evaluate``, used by per-epoch validation and
``--test-only`` alike). The forward itself (``inference_net``, ``run_batch``, ``predict_batch``) is klane.inference's,
the one ``klane eval``, ``klane infer`` and the app run; this module adds the DDP sharding.

- ``evaluate``: the benchmark scores of a loader's frames, sharded over DDP ranks (a DistributedSampler) and
  gathered into one result that equals the single-process one exactly (the padding the sampler adds to uneven
  splits is dropped).

Training validation runs ``eval.fuse`` and ``eval.precision`` (fused, fp32 by default): the network and precision
of ``klane eval``, so best.pt is picked by the number ``klane eval`` reports for it.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler, SequentialSampler

from klane.data import collate
from klane.eval.evaluate import EvalResult, aggregate, score_frame
from klane.inference import inference_net, predict_batch
from klane.train.distributed import DistInfo, gather_objects


def validation_loader(
    dataset,
    batch_size: int = 1,
    workers: int = 0,
    dist: DistInfo | None = None,
    pin_memory: bool = False,
    persistent_workers: bool = False,
) -> DataLoader:
    """The loader of ``evaluate``: the dataset in order, this rank's shard under DDP (DistributedSampler without
    shuffling; its padding of uneven splits is removed by ``evaluate``)."""
    dist = dist or DistInfo()
    if dist.enabled:
        sampler = DistributedSampler(dataset, num_replicas=dist.world_size, rank=dist.rank, shuffle=False)
    else:
        sampler = SequentialSampler(dataset)
    return DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=workers,
        collate_fn=collate,
        pin_memory=pin_memory,
        persistent_workers=persistent_workers and workers > 0,
        generator=torch.Generator().manual_seed(0),
    )


def evaluate(
    net: nn.Module, loader: DataLoader, device: torch.device, precision: str = "fp32", dist: DistInfo | None = None
) -> EvalResult:
    """Benchmark scores of ``net`` on the frames of ``loader`` (``validation_loader``; items carry ``index`` into
    ``loader.dataset.records``). Each rank scores its shard; the per-frame scores of all ranks are gathered, each
    frame once, in dataset order, so every rank returns the single-process result, exactly."""
    records = loader.dataset.records
    scores: dict[int, dict[str, float]] = {}
    for batch in loader:
        preds = predict_batch(net, batch, device, precision)
        for i, label, pred in zip(batch["index"].tolist(), batch["label"].numpy(), preds):
            scores[i] = score_frame(label, pred)
    merged: dict[int, dict[str, float]] = {}
    for part in gather_objects(dist or DistInfo(), scores):
        for i, frame_scores in part.items():
            merged.setdefault(i, frame_scores)  # a frame the sampler repeated to even the shards counts once
    per_frame, conditions = {}, {}
    for i in sorted(merged):
        ts = str(records[i].ts)
        per_frame[ts] = merged[i]
        conditions[ts] = tuple(getattr(records[i], "conditions", ()) or ())
    return aggregate(per_frame, conditions)


def validate(
    model: nn.Module,
    dataset,
    device: torch.device,
    batch_size: int = 1,
    workers: int = 0,
    precision: str = "fp32",
    fuse: bool = True,
    dist: DistInfo | None = None,
) -> EvalResult:
    """Benchmark scores of ``model`` on ``dataset`` (a klane.data.LaneDataset or one with ``records`` and the same
    items): ``evaluate`` of ``inference_net(model, device, fuse)`` (``model`` itself is left as it is)."""
    net = inference_net(model, device, fuse)
    loader = validation_loader(dataset, batch_size, workers, dist, pin_memory=device.type == "cuda")
    return evaluate(net, loader, device, precision, dist)


def headline(result: EvalResult) -> dict[str, float]:
    """Total conf and cls F1 (percent) of a result, the numbers the trainer logs and picks best.pt by."""
    return {"conf_f1": float(result.total["conf"]), "cls_f1": float(result.total["cls"])}
