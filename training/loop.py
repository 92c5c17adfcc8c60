"""The trainer behind `tinypose train`: data, DDP, AMP, accumulation, multi-scale, EMA, checkpoints, logs.

One optimiser step = `accumulate` micro-batches of `batch_size` images per process. Everything random is a
function of (seed, epoch, step), so a run resumed from `last.pt` continues with the same data order, input
sizes and learning-rate schedule: the sampler skips the micro-batches the killed run had already consumed.

Run folder `runs/NAME/`: `config.yaml` (resolved), `last.pt` (model + optimiser + EMA + step state, written
atomically at each epoch end and every `checkpoint_every_steps`), `best.pt` (the evaluated weights, EMA if
enabled, of the best validation ADD-S AUC), `results.csv` (per epoch), `results.png` (its curves, redrawn at
most once a minute and at the end) and TensorBoard events.
Distributed: launch with `torchrun --nproc_per_node N tinypose.py train ...` (NCCL on CUDA, gloo on CPU).
SIGTERM or SIGINT stops the run like `time_limit_s` does, at the next step boundary with last.pt written
(`training.stop_signals`); every process stops at the same step.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from model.checkpoint import checkpoint_dict
from model.errors import CheckpointError, ConfigError
from model.tinydetr_pose import build_model
from training.config import TrainConfig, resumed_config
from training.distributed import barrier, init_distributed, select_device
from training.ema import ModelEMA
from training.init_weights import initialise_weights
from training.losses import SetCriterion
from training.matcher import HungarianMatcher
from training.optim import build_optimizer, lr_factor, set_lr
from training.run_log import PLOT_EVERY_S, write_results
from training.stop_signals import StopRequests, ignore_stop_signals_in_worker
from training.train_data import SkipSampler, build_data, resize_batch, step_input_size, targets_to
from training.validation import validate

LOGGED_TERMS = ("class", "box", "giou", "center", "depth", "adds")


def atomic_save(data: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(data, tmp)
    os.replace(tmp, path)


@dataclass
class EpochTotals:
    """The epoch in progress so far, kept in last.pt: an epoch that a stop and `--resume` split in parts is
    logged (results.csv, and best.pt without validation) over all its steps, not only the last part's."""

    sums: dict[str, float] = field(default_factory=dict)  # per loss term, over the epoch's steps
    steps: int = 0
    images: int = 0
    seconds: float = 0.0  # spent in the epoch's steps (not the time between a stop and its resume)

    def add(self, terms: dict[str, float], images: int) -> None:
        for k, v in terms.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.steps += 1
        self.images += images

    def means(self) -> dict[str, float]:
        return {k: v / max(1, self.steps) for k, v in self.sums.items()}

    def images_per_s(self) -> float:
        return self.images / max(self.seconds, 1e-9)


@dataclass
class TrainState:
    """Where the run is; saved in last.pt so that `--resume` continues exactly."""

    epoch: int = 0  # the epoch in progress
    step: int = 0  # optimiser steps done
    batches_in_epoch: int = 0  # micro-batches of `epoch` already consumed
    best_metric: float = -math.inf
    history: list[dict[str, Any]] = field(default_factory=list)
    epoch_totals: EpochTotals = field(default_factory=EpochTotals)


# ----------------------------------------------------------------------------------------------------------
# The trainer


class Trainer:
    def __init__(
        self, config: TrainConfig, resume: bool = False, resume_overrides: tuple[str, ...] = ()
    ) -> None:
        """`resume`: continue `runs_dir/name` under its saved config, changed only by `resume_overrides`."""
        self.run_dir = Path(config.runs_dir) / config.name
        last = self.run_dir / "last.pt"
        resume_data = None
        resume_changes: list[str] = []
        if resume:
            if not last.is_file():
                raise CheckpointError(last, "nothing to resume (no last.pt)")
            resume_data = torch.load(last, map_location="cpu", weights_only=True)
            if "train_config" not in resume_data:
                raise CheckpointError(last, "not a training checkpoint (no train_config)")
            config, resume_changes = resumed_config(resume_data["train_config"], resume_overrides)
        elif last.exists():
            raise ConfigError(f"{self.run_dir} already holds a run; pass --resume or another --name")
        self.config = config
        device_kind = (
            "cuda"
            if config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available())
            else "cpu"
        )
        self.dist = init_distributed(device_kind)
        self.device = select_device(config.device, self.dist)
        torch.manual_seed(config.seed + self.dist.rank)
        self.bundle = build_data(config)

        model = build_model(config.model).to(self.device)
        self.init_report = (
            ("resumed" + (f", changed {', '.join(resume_changes)}" if resume_changes else ""))
            if resume_data
            else initialise_weights(model, config)
        )
        if self.dist.enabled and config.sync_bn and self.device.type == "cuda":
            model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
        self.model = model
        self.ema = ModelEMA(model, config.ema.decay, config.ema.tau) if config.ema.enabled else None
        self.optimizer = build_optimizer(model, config.optim, config.model.encoder.depth)
        self.ddp = (
            torch.nn.parallel.DistributedDataParallel(
                model, device_ids=[self.device.index] if self.device.type == "cuda" else None
            )
            if self.dist.enabled
            else model
        )
        self.criterion = SetCriterion(config.loss, HungarianMatcher(config.matcher), config.model.num_queries)
        self.use_amp = config.amp and self.device.type == "cuda"
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp)

        from training.data import collate

        self.sampler = torch.utils.data.DistributedSampler(
            self.bundle.train,
            self.dist.world_size,
            self.dist.rank,
            shuffle=True,
            seed=config.seed,
            drop_last=True,
        )
        self.skip_sampler = SkipSampler(self.sampler)
        self.loader = torch.utils.data.DataLoader(
            self.bundle.train,
            batch_size=config.batch_size,
            sampler=self.skip_sampler,
            collate_fn=collate,
            num_workers=config.data.workers,
            drop_last=True,
            pin_memory=self.device.type == "cuda",
            worker_init_fn=ignore_stop_signals_in_worker,
        )
        batches = len(self.loader)
        if batches < config.accumulate:
            raise ConfigError(
                f"{len(self.bundle.train)} training images give {batches} batches of {config.batch_size} per "
                f"process, fewer than accumulate={config.accumulate}"
            )
        self.steps_per_epoch = batches // config.accumulate
        if config.max_steps_per_epoch:
            self.steps_per_epoch = min(self.steps_per_epoch, config.max_steps_per_epoch)
        self.total_steps = self.steps_per_epoch * config.epochs
        self.state = TrainState()
        self.stop_requests = StopRequests()
        self.stopped_by: str | None = None  # why fit() ended early: "time_limit_s=..." or a signal's name
        if resume_data:
            self._restore(resume_data)
        self.writer = None
        self._plotted_at = -math.inf  # time.monotonic() of the last results.png
        if self.dist.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            (self.run_dir / "config.yaml").write_text(config.to_yaml())
            from torch.utils.tensorboard import SummaryWriter

            # On resume, TensorBoard hides the points a killed run logged after its last checkpoint (the
            # resumed run logs those steps again), instead of drawing each of them twice.
            purge_step = self.state.step + 1 if resume_data else None
            self.writer = SummaryWriter(str(self.run_dir), purge_step=purge_step)

    # -- checkpoints ----------------------------------------------------------------------------------------

    def _checkpoint(self, weights: torch.nn.Module) -> dict:
        return checkpoint_dict(
            weights,
            self.config.model,
            {
                "run": self.config.name,
                "step": self.state.step,
                "epoch": self.state.epoch,
                **self._object_metadata(),
            },
        )

    def _object_metadata(self) -> dict:
        """Class index -> BOP object id and each object's model box (metres), for evaluation and serving."""
        obj_ids = self.bundle.obj_ids
        models = self.bundle.models
        return {
            "obj_ids": obj_ids,
            "object_box_min_m": [models[i].bbox_min_m.tolist() for i in obj_ids],
            "object_box_size_m": [models[i].bbox_size_m.tolist() for i in obj_ids],
            "diameters_m": [float(models[i].diameter_m) for i in obj_ids],
        }

    def save_last(self) -> None:
        if not self.dist.is_main:
            return
        data = self._checkpoint(self.model)
        data.update(
            {
                "optimizer": self.optimizer.state_dict(),
                "scaler": self.scaler.state_dict(),
                "ema": self.ema.state_dict() if self.ema else None,
                "train_state": {
                    "epoch": self.state.epoch,
                    "step": self.state.step,
                    "batches_in_epoch": self.state.batches_in_epoch,
                    "best_metric": self.state.best_metric,
                    "history": self.state.history,
                    "total_steps": self.total_steps,
                    "epoch_totals": asdict(self.state.epoch_totals),
                },
                "train_config": self.config.to_dict(),
            }
        )
        atomic_save(data, self.run_dir / "last.pt")

    def _restore(self, data: dict) -> None:
        self.model.load_state_dict(data["model"])
        self.optimizer.load_state_dict(data["optimizer"])
        self.scaler.load_state_dict(data["scaler"])
        if self.ema and data.get("ema"):
            self.ema.load_state_dict(data["ema"])
        saved = data["train_state"]
        # Per epoch, not in total: `epochs` may change on resume, the data may not.
        saved_per_epoch = saved["total_steps"] // data["train_config"]["epochs"]
        if saved_per_epoch != self.steps_per_epoch:
            raise CheckpointError(
                self.run_dir / "last.pt",
                f"the data changed: the run had {saved_per_epoch} steps per epoch, "
                f"now {self.steps_per_epoch}",
            )
        self.state = TrainState(
            epoch=saved["epoch"],
            step=saved["step"],
            batches_in_epoch=saved["batches_in_epoch"],
            best_metric=saved["best_metric"],
            history=list(saved["history"]),
            epoch_totals=EpochTotals(**saved.get("epoch_totals", {})),  # absent in older checkpoints
        )

    # -- training -------------------------------------------------------------------------------------------

    def fit(self) -> Path:
        """Train to the configured end, or until `time_limit_s` or SIGTERM / SIGINT (see `stopped_by`)."""
        cfg = self.config
        self._fit_started = time.monotonic()
        with self.stop_requests:
            if self.dist.is_main:  # from here on a stop signal is handled
                print(
                    f"tinypose train: {self.run_dir} | {self.init_report} | {self.total_steps} steps",
                    flush=True,
                )
            while self.state.epoch < cfg.epochs:
                if not self.train_epoch():
                    break
                self.state.epoch += 1
                self.state.batches_in_epoch = 0
                self.state.epoch_totals = EpochTotals()
                self.end_epoch()  # writes last.pt
                if self.state.epoch < cfg.epochs:  # a signal during the epoch's end (validation) stops here
                    self.stopped_by = self._stop_reason(check_time=False)
                    if self.stopped_by:
                        break
        if self.stopped_by and self.dist.is_main:
            print(
                f"tinypose train: stopped after step {self.state.step} of {self.total_steps} "
                f"({self.stopped_by}); last.pt written, --resume continues",
                flush=True,
            )
        if self.writer:
            self.writer.close()
        barrier(self.dist)
        return self.run_dir

    def train_epoch(self) -> bool:
        """One epoch from where the run is; False when a stop cut it short (last.pt is then written)."""
        from tqdm import tqdm

        cfg = self.config
        epoch = self.state.epoch
        self.sampler.set_epoch(epoch)
        self.bundle.train.set_epoch(epoch)
        first_step = self.state.batches_in_epoch // cfg.accumulate
        self.skip_sampler.skip = self.state.batches_in_epoch * cfg.batch_size
        batches = iter(self.loader)
        self.ddp.train()
        totals = self.state.epoch_totals
        seconds_before = totals.seconds
        images_seen, start = 0, time.perf_counter()
        progress = tqdm(
            range(first_step, self.steps_per_epoch),
            desc=f"epoch {epoch + 1}/{cfg.epochs}",
            disable=not self.dist.is_main,
            dynamic_ncols=True,
        )
        for _ in progress:
            factor = lr_factor(self.state.step, self.total_steps, cfg.optim)
            set_lr(self.optimizer, factor)
            terms = self.train_step(batches)
            step_images = cfg.batch_size * cfg.accumulate * self.dist.world_size
            images_seen += step_images
            totals.add(terms, step_images)
            elapsed = time.perf_counter() - start
            totals.seconds = seconds_before + elapsed
            rate = images_seen / max(elapsed, 1e-9)
            progress.set_postfix(
                loss=f"{terms['loss']:.3f}", adds=f"{terms.get('adds', 0):.4f}", img_s=f"{rate:.1f}"
            )
            if self.writer and self.state.step % cfg.log_every == 0:
                for k, v in terms.items():
                    self.writer.add_scalar(f"train/{k}", v, self.state.step)
                self.writer.add_scalar("train/lr", cfg.optim.lr * factor, self.state.step)
            self.stopped_by = self._stop_reason()
            every = cfg.checkpoint_every_steps
            if self.stopped_by or (every and self.state.step % every == 0):
                self.save_last()
            if self.stopped_by:
                break
        progress.close()
        self._epoch_means = totals.means()
        self._epoch_rate = totals.images_per_s()
        return not self.stopped_by

    def _stop_reason(self, check_time: bool = True) -> str | None:
        """Why the run should stop now, if it should: a signal's name or `time_limit_s`; None to go on.

        The time limit is checked after optimiser steps only (`check_time`), so that a resumed run always
        makes progress.

        Under DDP the processes agree (the largest code wins: a signal's number over the time limit's 1), so
        every one stops at the same step, with the same reason, even when a signal reached only some."""
        limit = self.config.time_limit_s
        signalled = self.stop_requests.received
        if signalled:
            code = int(signalled)
        else:
            code = int(check_time and bool(limit) and time.monotonic() - self._fit_started >= limit)
        if self.dist.enabled:
            flag = torch.tensor([float(code)], device=self.device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            code = int(flag.item())
        if code > 1:
            return signal.Signals(code).name
        return f"time_limit_s={limit:g}" if code == 1 else None

    def train_step(self, batches: Iterator) -> dict[str, float]:
        cfg = self.config
        size = step_input_size(cfg, self.state.step)
        logged: dict[str, float] = {}
        for micro in range(cfg.accumulate):
            images, intrinsics, targets, _ = next(batches)
            if size is not None:
                images, intrinsics, targets = resize_batch(images, intrinsics, targets, size)
            images, intrinsics = images.to(self.device, non_blocking=True), intrinsics.to(self.device)
            targets = targets_to(targets, self.device)
            last = micro == cfg.accumulate - 1
            sync = self.ddp.no_sync() if self.dist.enabled and not last else contextlib.nullcontext()
            with sync:
                with torch.autocast(self.device.type, dtype=torch.float16, enabled=self.use_amp):
                    outputs = self.ddp(images, intrinsics)
                result = self.criterion(outputs, targets, tuple(images.shape[-2:]))
                if not torch.isfinite(result.total):
                    raise FloatingPointError(f"non-finite loss at step {self.state.step}: {result.terms}")
                self.scaler.scale(result.total / cfg.accumulate).backward()
            logged["loss"] = logged.get("loss", 0.0) + float(result.total.detach()) / cfg.accumulate
            for name in LOGGED_TERMS:
                if name in result.terms:
                    logged[name] = logged.get(name, 0.0) + float(result.terms[name].detach()) / cfg.accumulate
            self.state.batches_in_epoch += 1
        self.scaler.unscale_(self.optimizer)
        if cfg.optim.clip_max_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.optim.clip_max_norm)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.optimizer.zero_grad(set_to_none=True)
        if self.ema:
            self.ema.update(self.model)
        self.state.step += 1
        return logged

    def end_epoch(self) -> None:
        cfg = self.config
        metrics: dict[str, float] = {}
        evaluated = self.ema.module if self.ema else self.model
        validating = self.bundle.val is not None and self.state.epoch % cfg.val_every == 0
        if validating and self.dist.is_main:
            metrics = validate(evaluated, self.bundle, cfg, self.device)
        barrier(self.dist)
        row = {
            "epoch": self.state.epoch,
            "step": self.state.step,
            "time": round(time.time(), 3),
            "lr": cfg.optim.lr * lr_factor(max(0, self.state.step - 1), self.total_steps, cfg.optim),
            "images_per_s": self._epoch_rate,
            **self._epoch_means,
            **metrics,
        }
        self.state.history.append(row)
        if self.dist.is_main:
            # Best by validation ADD-S AUC; without validation, by the (negated) training loss.
            score = metrics.get("val_auc_adds", -self._epoch_means.get("loss", math.inf))
            if metrics and not math.isfinite(score):
                score = -math.inf
            if score > self.state.best_metric:
                self.state.best_metric = score
                atomic_save(self._checkpoint(evaluated), self.run_dir / "best.pt")
            self.save_last()
            now = time.monotonic()
            plot = self.state.epoch == cfg.epochs or now - self._plotted_at >= PLOT_EVERY_S
            write_results(self.run_dir, self.state.history, plot=plot)
            if plot:
                self._plotted_at = now
            if self.writer:
                for k, v in {**self._epoch_means, **metrics}.items():
                    self.writer.add_scalar(f"epoch/{k}", v, self.state.epoch)
                self.writer.flush()


def train(config: TrainConfig, resume: bool = False, resume_overrides: tuple[str, ...] = ()) -> Path:
    """Train (or resume) a run; returns its folder."""
    return Trainer(config, resume=resume, resume_overrides=resume_overrides).fit()
