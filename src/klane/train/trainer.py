"""The training loop: Adam + cosine annealing over all iterations, validation with the benchmark, exact resume.
The loss is the network head's (``klane.models.losses.loss_for``: grid-seg or the RowRef row loss).

Run folder (written by rank 0 only; default ``runs/<name>-<time>``, the same on every rank):
    config.json     the ExperimentConfig (dataclasses.asdict)
    metrics.jsonl   one JSON line per logged step (losses averaged over the steps since the last line and over the
                    ranks) and per validation
    last.pt         resume checkpoint, rewritten every ``train.ckpt_every`` steps and at every epoch end (in a
                    background thread from a snapshot taken at the step, ``train.ckpt_async``)
    best.pt         the checkpoint with the best validation total conf F1
    run.json        the start summary (config name, klane/torch/Python versions, device, precision, frames, seed,
                    folder) of the run and of every resume of it, as printed at the start
    tb/             TensorBoard scalars (when tensorboard is installed and train.tensorboard is on, the default)

GPU speed (docs/gpu.md): inputs travel sparse and are made dense on the device, the DataLoader and its workers
live for the whole run, losses are read back only every ``train.log_every`` steps, validation is sharded over the
ranks (klane.train.validate.evaluate: the fused network in ``eval.precision``, as ``klane eval`` runs it) and every
rank gets the same scores, so every rank agrees on best.pt.

Exactness: the data order of epoch ``e`` is a pure function of (seed, e) (DistributedSampler.set_epoch), the
checkpoint stores the position inside the epoch, model, optimiser (including the scheduled lr), scheduler,
step counters and every rank's RNG states, and DataLoaders draw from private generators so they never advance
the global RNG. A run killed at any moment and resumed from last.pt therefore ends with the same weights, bit for bit on
CPU, as the uninterrupted run. Files are written atomically, so a half-written checkpoint never has a name.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import BatchSampler, DataLoader, DistributedSampler

from klane.atomic import atomic_write_text, numbered_backup
from klane.config import ExperimentConfig, check_plugins, config_from_dict
from klane.data import build_dataset, collate
from klane.data.batches import input_kind, model_inputs
from klane.errors import InputError
from klane.inference import inference_net
from klane.models import build
from klane.models.checkpoint import CKPT_FORMAT, read_checkpoint
from klane.models.losses import loss_for
from klane.models.runtime import autocast, grad_scaler, resolve_precision, set_tf32, to_channels_last
from klane.outputs import check_output_folder, probe_writable
from klane.train import distributed as kdist
from klane.train.checkpointing import CheckpointWriter, remove_stale_temps, snapshot
from klane.train.rng import rng_state, seed_everything, set_rng_state
from klane.train.runlock import RunLock
from klane.train.validate import evaluate, headline, validation_loader

log = logging.getLogger(__name__)


@dataclass
class TrainResult:
    run_dir: Path
    epochs: int
    steps: int
    best_f1: float | None
    history: list[dict[str, Any]] = field(default_factory=list)


class EpochBatches:
    """The batches of ``sampler``'s current epoch (``sampler.set_epoch``) from batch ``start`` on: the batch sampler
    of the run's one DataLoader, whose workers then live for the whole run (a resumed epoch starts mid-way)."""

    def __init__(self, sampler: DistributedSampler, batch_size: int):
        self.sampler, self.batch_size, self.start = sampler, batch_size, 0

    def __iter__(self):
        indices = list(self.sampler)[self.start * self.batch_size :]
        return iter(list(BatchSampler(indices, self.batch_size, drop_last=False)))

    def __len__(self) -> int:
        return max(0, math.ceil(len(self.sampler) / self.batch_size) - self.start)


def _loader(dataset, batches, workers: int, pin: bool, persistent: bool) -> DataLoader:
    return DataLoader(
        dataset,
        batch_sampler=batches,
        num_workers=workers,
        collate_fn=collate,
        pin_memory=pin,
        persistent_workers=persistent and workers > 0,
        generator=torch.Generator().manual_seed(0),  # never touch the global RNG
    )


RUN_FILES = ("config.json", "run.json", "metrics.jsonl", "last.pt", "best.pt")  # what a run writes (and tb/)


def default_run_dir(cfg: ExperimentConfig, info: kdist.DistInfo) -> Path:
    """``runs/<name>-<time>``, rank 0's time on every rank (each rank's clock would name its own folder)."""
    return Path(kdist.broadcast_object(info, f"runs/{cfg.name}-{time.strftime('%Y%m%d-%H%M%S')}"))


class Trainer:
    """Train one ExperimentConfig into ``run_dir`` (None: ``default_run_dir``); ``resume=True`` continues from
    ``run_dir/last.pt`` (``state``: that file's contents when the caller read it already); ``resume="auto"``
    continues the run in ``run_dir`` when it holds one of the same experiment and starts it otherwise
    (``train_or_resume``); ``overwrite=True`` starts a new run in a folder that holds one (its run files are kept
    as numbered backups). Rank 0 holds the run-folder lock (klane.train.runlock) for the whole run."""

    def __init__(
        self,
        cfg: ExperimentConfig,
        run_dir: str | os.PathLike | None = None,
        resume: bool | str = False,
        overwrite: bool = False,
        state: dict[str, Any] | None = None,
        plugins: Collection[str] = (),
    ):
        # cfg's sizes and ranges were checked when it was made (klane.config)
        check_plugins(cfg, plugins, where=f"{Path(run_dir) / 'last.pt'}" if resume is True else "the config")
        if resume == "auto" and run_dir is None:
            raise InputError("--resume auto needs --out RUN_DIR (the folder the same command finds again)")
        self.cfg = cfg
        self.plugins = tuple(plugins)
        self.auto = resume == "auto"
        self.resume = resume is True
        self.overwrite = overwrite and not resume
        self.dist, self.device = kdist.init_distributed(cfg.train.device, cfg.train.dist_timeout_s)
        self.run_dir = Path(run_dir) if run_dir is not None else default_run_dir(cfg, self.dist)
        self.precision = resolve_precision(cfg.train.precision, self.device)
        self.channels_last = cfg.train.channels_last and self.device.type == "cuda"
        self.is_main = self.dist.is_main
        self._resume_state = state
        self._writer = CheckpointWriter(background=cfg.train.ckpt_async)
        self._tb = None

    # ---- set-up -------------------------------------------------------------------------------------------
    def _take_run_lock(self) -> RunLock | None:
        """Rank 0 takes the run folder's lock; a refusal reaches every rank (one line naming the holder)."""
        lock, refusal = None, None
        if self.is_main and not (self.run_dir.exists() and not self.run_dir.is_dir()):  # a file: refused later
            try:
                lock = RunLock(self.run_dir)
            except InputError as exc:
                refusal = str(exc)
            except OSError as exc:  # e.g. a read-only folder: the write probe below names it
                log.warning("%s: no run lock (%s)", self.run_dir, exc)
        refusal = kdist.broadcast_object(self.dist, refusal)
        if refusal:
            raise InputError(refusal)
        return lock

    def _choose_auto(self) -> None:
        """``--resume auto``: continue the run in the folder when it holds a last.pt of this experiment, start it
        when it holds none (again, when a run was killed before its first checkpoint), refuse another experiment.
        Rank 0's view of the folder decides for every rank."""
        path = self.run_dir / "last.pt"
        if kdist.broadcast_object(self.dist, path.is_file()):
            state = read_checkpoint(path)
            saved = config_from_dict(state["config"], where=str(path))
            _same_experiment(saved, self.cfg, path)
            train = dataclasses.replace(
                saved.train, dist_timeout_s=self.cfg.train.dist_timeout_s, progress=self.cfg.train.progress
            )
            self.cfg = dataclasses.replace(saved, train=train)
            self.resume, self._resume_state = True, state
            restarts = {
                k: os.environ[k]
                for k in ("TORCHELASTIC_RESTART_COUNT", "SLURM_RESTART_COUNT")
                if os.environ.get(k, "0") != "0"
            }
            log.info(
                "--resume auto: continuing %s (%s)",
                self.run_dir,
                ", ".join(f"{k}={v}" for k, v in restarts.items()) or "restarted by hand",
            )
            return
        saved_json = self.run_dir / "config.json"
        if saved_json.is_file():
            try:
                saved = config_from_dict(json.loads(saved_json.read_text(encoding="utf-8")), where=str(saved_json))
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise InputError(f"{saved_json}: not a run's config.json ({exc})") from None
            _same_experiment(saved, self.cfg, saved_json)
            self.overwrite = True  # killed before its first checkpoint: start again (its log kept as a backup)

    def _check_run_dir(self) -> None:
        """Before any work: a new run refuses a folder holding a run unless ``overwrite``; the folder must be
        writable (a read-only or full disk fails here, not at the first checkpoint)."""
        if self.resume:
            probe_writable(self.run_dir, "--resume")
            return
        if (self.run_dir / "last.pt").exists() and not self.overwrite:
            raise FileExistsError(
                f"{self.run_dir}: already holds a run (last.pt); continue it with --resume "
                f"{self.run_dir} or start over with --overwrite"
            )
        check_output_folder(self.run_dir, RUN_FILES, overwrite=self.overwrite)

    def _prepare_run_dir(self) -> None:
        """After the set-up succeeded: create the folder; a new run writes config.json and, with ``overwrite``,
        moves the old run's checkpoints and log aside as ``<name>.<n>.bak`` (a kill of the new run loses nothing)."""
        if not self.is_main:
            return
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.resume:
            return
        if self.overwrite:
            for name in ("last.pt", "best.pt", "metrics.jsonl"):
                path = self.run_dir / name
                if numbered_backup(path) is not None:
                    path.unlink()  # its copy is complete beside it
        atomic_write_text(self.run_dir / "config.json", self.cfg.to_json() + "\n")

    def _setup(self) -> None:
        t, d = self.cfg.train, self.cfg.data
        if t.threads > 0:
            torch.set_num_threads(t.threads)
        cuda = self.device.type == "cuda"
        if cuda:
            torch.backends.cudnn.benchmark = t.cudnn_benchmark
            set_tf32(t.tf32)
        seed_everything(t.seed)
        self.model = build(self.cfg.model, plugins=self.plugins).to(self.device)  # --plugin MODULE only
        if self.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.loss = loss_for(self.model)  # the head's loss: lane_loss (grid-seg, plugins) or row_loss (RowRef)
        self.kind = input_kind(self.model, d.input)
        self.train_set = build_dataset(d, d.train_split, self.kind, d.max_train_frames, self.plugins)
        self.val_set = self.val_loader = None
        if t.val_every > 0:
            try:
                self.val_set = build_dataset(d, d.val_split, self.kind, d.max_val_frames, self.plugins)
            except FileNotFoundError as exc:
                log.warning("no validation: %s", exc)
        self.sampler = DistributedSampler(
            self.train_set, num_replicas=self.dist.world_size, rank=self.dist.rank, shuffle=True, seed=t.seed
        )
        self.batches = EpochBatches(self.sampler, t.batch_size)
        self.loader = _loader(self.train_set, self.batches, d.workers, cuda and d.pin_memory, d.persistent_workers)
        if self.val_set is not None:
            self.val_loader = validation_loader(
                self.val_set,
                self.cfg.eval.batch_size,
                d.workers,
                self.dist,
                pin_memory=cuda and d.pin_memory,
                persistent_workers=d.persistent_workers,
            )
        self.steps_per_epoch = math.ceil(len(self.sampler) / t.batch_size)
        self.total_steps = max(1, t.epochs * self.steps_per_epoch)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=t.lr, weight_decay=t.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(
            self.optimizer, T_max=self.total_steps, eta_min=t.min_lr
        )
        self.scaler = grad_scaler(self.device, self.precision)  # enabled for fp16 only
        self.net = self.model
        if self.dist.enabled:
            ids = [self.device.index] if cuda else None
            self.net = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        self.epoch, self.epoch_step, self.step = 0, 0, 0
        self.best_f1: float | None = None
        self.history: list[dict[str, Any]] = []
        self._window: torch.Tensor | None = None  # summed losses since the last log line, on the device
        self._window_steps = 0
        if self.resume:
            self._load_resume()

    def _load_resume(self) -> None:
        path = self.run_dir / "last.pt"
        state = self._resume_state if self._resume_state is not None else read_checkpoint(path)
        self._resume_state = None
        if state.get("world_size", 1) != self.dist.world_size:
            raise ValueError(
                f"{path}: saved with world size {state.get('world_size', 1)}, "
                f"resumed with {self.dist.world_size}; resume with the same number of processes"
            )
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if "scaler" in state:
            self.scaler.load_state_dict(state["scaler"])
        self.epoch, self.epoch_step, self.step = state["epoch"], state["epoch_step"], state["step"]
        steps = kdist.gather_objects(self.dist, self.step)
        if len(set(steps)) > 1:  # ranks that resumed different files would hang in their first collective
            raise ValueError(
                f"{path}: the ranks read checkpoints of different steps {steps}; resume every rank "
                "from the same last.pt (one shared run folder)"
            )
        self.best_f1 = state.get("best_f1")
        ranks = state.get("rng_ranks")
        set_rng_state(ranks[self.dist.rank] if ranks else state["rng"], self.device)  # this rank's, its GPU only
        if self.is_main:
            remove_stale_temps(self.run_dir, RUN_FILES)
            self._truncate_metrics(self.step)
        log.info("resumed %s at epoch %d, step %d", self.run_dir, self.epoch, self.step)

    def _truncate_metrics(self, step: int) -> None:
        """Drop log lines the killed run wrote after its last checkpoint (they are written again)."""
        path = self.run_dir / "metrics.jsonl"
        if not path.exists():
            return
        kept = []
        for line in path.read_text().splitlines():
            try:
                if json.loads(line).get("step", 0) <= step:
                    kept.append(line)
            except json.JSONDecodeError:
                continue  # a torn last line from the kill
        atomic_write_text(path, "".join(f"{k}\n" for k in kept))

    # ---- state ------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The resume state (live tensors: ``snapshot`` it before training goes on). Every rank calls it: the RNG
        states of all ranks are gathered into it."""
        rngs = kdist.gather_objects(self.dist, rng_state(self.device))
        state = {
            "format": CKPT_FORMAT,
            "model": self.model.state_dict(),
            "config": self.cfg.to_dict(),
            "epoch": self.epoch,
            "epoch_step": self.epoch_step,
            "step": self.step,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "rng": rngs[0],
            "sampler": {"seed": self.cfg.train.seed, "epoch": self.epoch, "position": self.epoch_step},
            "world_size": self.dist.world_size,
            "best_f1": self.best_f1,
        }
        if self.dist.enabled:
            state["rng_ranks"] = rngs
        if self.scaler.is_enabled():
            state["scaler"] = self.scaler.state_dict()
        return state

    def _save(self, name: str) -> None:
        """Every rank calls it (the RNG states are gathered); rank 0 writes, in the background by default."""
        state = self.state_dict()
        if self.is_main:
            self._writer.write(self.run_dir / name, snapshot(state))

    def _log(self, record: dict[str, Any]) -> None:
        if not self.is_main:
            return
        with open(self.run_dir / "metrics.jsonl", "a", encoding="utf-8") as f:
            f.write(json.dumps(record) + "\n")
        if self._tb is not None:
            for key, value in record.items():
                if isinstance(value, (int, float)) and key not in ("step", "epoch"):
                    self._tb.add_scalar(key, value, record.get("step", self.step))

    def _open_tensorboard(self) -> None:
        if not (self.cfg.train.tensorboard and self.is_main):
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # the start summary says so, with how to install it
            return
        self._tb = SummaryWriter(str(self.run_dir / "tb"))

    def _announce(self) -> None:
        """Print the start summary and record it in run.json (a resume appends to its ``resumes``)."""
        if not self.is_main:
            return
        summary = run_summary(self)
        print(render_summary(summary), flush=True)
        record_summary(self.run_dir / "run.json", summary, resumed=self.resume, backup=self.overwrite)

    # ---- loop ---------------------------------------------------------------------------------------------
    def _train_step(self, batch: dict[str, torch.Tensor]) -> None:
        """One optimiser step. The losses stay on the device (summed into the log window): no host sync."""
        self.net.train()
        inputs = model_inputs(batch, self.device)
        if self.channels_last:
            inputs = to_channels_last(inputs)
        with autocast(self.device, self.precision):
            out = self.net(inputs)
            out = {k: v.float() for k, v in out.items()}
            loss, parts = self.loss(out, batch["label"])  # the label is checked on the host, then moved
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        if self.cfg.train.grad_clip > 0:
            self.scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.train.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        values = torch.stack([loss.detach().float(), *(v.detach().float() for v in parts.values())])
        self._window = values if self._window is None else self._window + values
        self._window_names = ["loss", *parts]
        self._window_steps += 1

    def _read_losses(self) -> dict[str, float]:
        """The mean losses of the log window, averaged over the ranks: the one read-back (host sync) per line."""
        mean = kdist.mean_over_ranks(self.dist, self._window / self._window_steps)
        self._window, self._window_steps = None, 0
        return dict(zip(self._window_names, mean.tolist()))

    def _run_epoch(self, bar) -> None:
        t = self.cfg.train
        self.sampler.set_epoch(self.epoch)
        self.batches.start = self.epoch_step
        tick, window = time.perf_counter(), 0
        for batch in self.loader:
            self._train_step(batch)
            self.step += 1
            self.epoch_step += 1
            window += 1
            if bar is not None:
                bar.update(1)
            if self.step % max(1, t.log_every) == 0 or self.epoch_step == self.steps_per_epoch:
                values = self._read_losses()
                now = time.perf_counter()
                rate = window / max(now - tick, 1e-9)
                tick, window = now, 0
                lr = self.optimizer.param_groups[0]["lr"]
                log.debug("step=%d loss=%.5f lr=%.3g it/s=%.2f", self.step, values["loss"], lr, rate)
                self._log({"step": self.step, "epoch": self.epoch, "lr": lr, "it_s": round(rate, 4), **values})
                if bar is not None:
                    bar.set_postfix(loss=f"{values['loss']:.4f}", epoch=self.epoch + 1)
            if t.ckpt_every > 0 and self.step % t.ckpt_every == 0 and self.epoch_step < self.steps_per_epoch:
                self._save("last.pt")

    def _validate(self) -> dict[str, Any]:
        """Scores of the current weights on every rank (each scores its shard; klane.train.validate.evaluate)."""
        net = inference_net(self.model, self.device, self.cfg.eval.fuse)
        result = evaluate(net, self.val_loader, self.device, self.cfg.eval.precision, self.dist)
        return headline(result)

    def fit(self) -> TrainResult:
        lock = None
        threads = torch.get_num_threads()  # train.threads applies to the run only, not to what the caller does next
        try:
            lock = self._take_run_lock()
            if self.auto:
                self._choose_auto()
            return self._fit()
        finally:
            if lock is not None:
                lock.release()  # after the last checkpoint write and the final barrier
            kdist.shutdown(self.dist)
            torch.set_num_threads(threads)

    def _fit(self) -> TrainResult:
        self._check_run_dir()
        self._setup()
        self._prepare_run_dir()
        self._open_tensorboard()
        self._announce()
        t = self.cfg.train
        bar = None
        if t.progress and self.is_main:
            from tqdm import tqdm

            bar = tqdm(total=self.total_steps, initial=self.step, unit="it", desc=self.cfg.name, dynamic_ncols=True)
        try:
            while self.epoch < t.epochs:
                if self.epoch_step < self.steps_per_epoch:
                    self._run_epoch(bar)
                done = self.epoch + 1
                if self.val_set is not None and (done % t.val_every == 0 or done == t.epochs):
                    scores = self._validate()  # the same on every rank, so every rank agrees on best_f1
                    self._log({"step": self.step, "epoch": self.epoch, "val": scores})
                    self.history.append({"epoch": done, **scores})
                    f1 = scores["conf_f1"]
                    if self.best_f1 is None or f1 > self.best_f1:
                        self.best_f1 = f1
                        self.epoch, self.epoch_step = done, 0
                        self._save("best.pt")
                self.epoch, self.epoch_step = done, 0
                self._save("last.pt")
            self._writer.wait()  # a failed write fails the run
        finally:
            self._writer.wait(raise_error=False)  # an error of training itself is not replaced by the writer's
            self.loader = self.val_loader = None  # persistent workers end with their loaders
            if bar is not None:
                bar.close()
            if self._tb is not None:
                self._tb.close()
        kdist.barrier(self.dist)
        return TrainResult(self.run_dir, self.epoch, self.step, self.best_f1, self.history)


def run_summary(trainer: Trainer) -> dict[str, Any]:
    """What a run is about to do: config name, versions, device, precision, frames, seed, folder, logging."""
    import platform

    import klane

    cfg, d = trainer.cfg, trainer.cfg.data
    tb = str(trainer.run_dir / "tb") if trainer._tb is not None else None
    return {
        "config": cfg.name,
        "network": cfg.model.name,
        "klane": klane.__version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "device": str(trainer.device) + (f" x{trainer.dist.world_size}" if trainer.dist.world_size > 1 else ""),
        "precision": trainer.precision,
        "data_root": d.data_root,
        "train_split": d.train_split,
        "train_frames": len(trainer.train_set),
        "val_split": d.val_split if trainer.val_set is not None else None,
        "val_frames": len(trainer.val_set) if trainer.val_set is not None else 0,
        "val_every": cfg.train.val_every,
        "epochs": cfg.train.epochs,
        "batch_size": cfg.train.batch_size,
        "steps": trainer.total_steps,
        "seed": cfg.train.seed,
        "run_dir": str(trainer.run_dir),
        "start_step": trainer.step,
        "tensorboard": tb,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def render_summary(s: dict[str, Any]) -> str:
    """The start summary as a few lines of text."""
    val = f"{s['val_frames']} frames of {s['val_split']} every {s['val_every']} epochs" if s["val_split"] else "none"
    tb = (
        f"{s['tensorboard']} (tensorboard --logdir {s['tensorboard']})"
        if s["tensorboard"]
        else "off (pip install 'klane[tensorboard]', train.tensorboard=true)"
    )
    start = f", resumed at step {s['start_step']}" if s["start_step"] else ""
    return "\n".join(
        (
            f"klane train: {s['config']} ({s['network']}) into {s['run_dir']}{start}",
            f"  klane {s['klane']}, torch {s['torch']}, Python {s['python']}; device {s['device']}, precision {s['precision']}",
            f"  data {s['data_root']}: train {s['train_frames']} frames ({s['train_split']}); validation {val}",
            f"  {s['epochs']} epochs, batch {s['batch_size']}, {s['steps']} steps, seed {s['seed']}; TensorBoard {tb}",
        )
    )


def record_summary(path: Path, summary: dict[str, Any], resumed: bool, backup: bool) -> None:
    """Write run.json: the summary of the run's start, and with ``resumed`` the earlier start kept and this one
    appended to ``resumes``; ``backup`` (a new run over an old one) keeps the old file as run.json.<n>.bak."""
    old = None
    if path.exists():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = None
    if resumed and isinstance(old, dict):
        data = {**old, "resumes": [*old.get("resumes", []), summary]}
    else:
        if backup and old is not None:
            numbered_backup(path)
        data = {**summary, "resumes": []}
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def train(
    cfg: ExperimentConfig,
    run_dir: str | os.PathLike | None = None,
    overwrite: bool = False,
    plugins: Collection[str] = (),
) -> TrainResult:
    """Train ``cfg`` into ``run_dir`` (which must not hold a run yet, unless ``overwrite``; None:
    ``runs/<name>-<time>``, the same folder on every rank). ``plugins``: the modules a ``"module:callable"``
    ``model.name`` or ``data.source`` may be imported from (``--plugin``); any other such name is refused."""
    return Trainer(cfg, run_dir, overwrite=overwrite, plugins=plugins).fit()


def train_or_resume(cfg: ExperimentConfig, run_dir: str | os.PathLike, plugins: Collection[str] = ()) -> TrainResult:
    """``klane train --resume auto``: train ``cfg`` into ``run_dir``, or continue the run there from its last
    complete checkpoint when it holds one of the same experiment (the configs equal apart from
    ``train.dist_timeout_s`` and ``train.progress``); a different experiment is refused. The same command line,
    rerun by torchrun's elastic agent after a rank died or by SLURM after a requeue, therefore continues the job."""
    return Trainer(cfg, run_dir, resume="auto", plugins=plugins).fit()


_MAY_DIFFER = ("train.dist_timeout_s", "train.progress")  # what a resumed run may change


def _flat(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict):
        return {k: v for key, value in data.items() for k, v in _flat(value, f"{prefix}{key}.").items()}
    return {prefix[:-1]: data}


def _same_experiment(saved: ExperimentConfig, given: ExperimentConfig, where: Path) -> None:
    """Refuse ``given`` when it is not ``saved``'s experiment, naming the first key that differs."""
    a, b = (_flat(json.loads(json.dumps(c.to_dict()))) for c in (saved, given))
    for key in sorted(set(a) | set(b)):
        if key not in _MAY_DIFFER and a.get(key) != b.get(key):
            raise InputError(
                f"{where}: holds another experiment ({key}={a.get(key)!r} there, {b.get(key)!r} on this "
                "command line); --resume auto continues only the same one: give another --out"
            )


def resume(
    run_dir: str | os.PathLike, dist_timeout_s: float | None = None, plugins: Collection[str] = ()
) -> TrainResult:
    """Continue the run in ``run_dir`` from its last.pt, with the config the run was started with (read once);
    ``dist_timeout_s`` replaces the saved ``train.dist_timeout_s`` (the cluster's, not the run's). A
    ``"module:callable"`` name in the checkpoint is imported only from a module ``plugins`` names (``--plugin``):
    a run folder from someone else never runs code by being resumed."""
    run_dir = Path(run_dir)
    path = run_dir / "last.pt"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir}: no last.pt to resume from")
    state = read_checkpoint(path)
    cfg = config_from_dict(state["config"], where=str(path))
    if dist_timeout_s is not None:
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, dist_timeout_s=float(dist_timeout_s)))
    return Trainer(cfg, run_dir, resume=True, state=state, plugins=plugins).fit()
