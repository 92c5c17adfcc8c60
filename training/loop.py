"""The trainer behind `tinypose train`: data, DDP, AMP, accumulation, multi-scale, EMA, checkpoints, logs.

One optimiser step = `accumulate` micro-batches of `batch_size` images per process. Everything random is a
function of (seed, epoch, step), so a run resumed from `last.pt` continues with the same data order, input
sizes and learning-rate schedule: the sampler skips the micro-batches the killed run had already consumed.

Run folder `runs/NAME/`: `config.yaml` (resolved), `last.pt` (model + optimiser + EMA + step state, written
atomically at each epoch end and every `checkpoint_every_steps`), `best.pt` (the evaluated weights, EMA if
enabled, of the best validation ADD-S AUC), `results.csv` / `results.png` (per epoch) and TensorBoard events.
Distributed: launch with `torchrun --nproc_per_node N tinypose.py train ...` (NCCL on CUDA, gloo on CPU).
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import math
import os
import random
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F

from model.checkpoint import checkpoint_dict, read_checkpoint
from model.config import ModelConfig
from model.errors import CheckpointError, ConfigError
from model.postprocess import postprocess
from model.tinydetr_pose import QUERY_TABLES, build_model
from training.config import TrainConfig, resumed_config
from training.ema import ModelEMA
from training.losses import SetCriterion
from training.matcher import HungarianMatcher
from training.optim import build_optimizer, lr_factor, set_lr

LOGGED_TERMS = ("class", "box", "giou", "center", "depth", "adds")


# ----------------------------------------------------------------------------------------------------------
# Distributed set-up


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_distributed(device_kind: str) -> DistInfo:
    """Join the process group torchrun describes in the environment (a no-op when run alone)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return DistInfo()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device_kind == "cuda" else "gloo")
    return DistInfo(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def select_device(name: str, info: DistInfo) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("device=cuda but no CUDA device is available")
        torch.cuda.set_device(info.local_rank)
        return torch.device("cuda", info.local_rank)
    return torch.device(name)


class SkipSampler(torch.utils.data.Sampler):
    """A sampler that drops its first `skip` indices once (to resume inside an epoch)."""

    def __init__(self, base: torch.utils.data.Sampler, skip: int = 0) -> None:
        self.base = base
        self.skip = skip

    def __iter__(self) -> Iterator[int]:
        skip, self.skip = self.skip, 0
        return itertools.islice(iter(self.base), skip, None)

    def __len__(self) -> int:
        return len(self.base)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------------------
# Data


@dataclass
class DataBundle:
    train: torch.utils.data.Dataset
    val: torch.utils.data.Dataset | None
    val_records: list
    models: dict
    label_map: dict[int, int]


def build_data(config: TrainConfig) -> DataBundle:
    """The BOP training and validation datasets of the config (objects outside `data.objects` ignored)."""
    from model.errors import DatasetError
    from training.augment import AugmentConfig
    from training.bop import BopDataset
    from training.data import PoseDataset, label_map_from_obj_ids

    data = config.data
    dataset = BopDataset(data.root)
    all_models = dataset.models(num_points=data.num_points, seed=config.seed)
    obj_ids = list(data.objects) or dataset.obj_ids
    missing = sorted(set(obj_ids) - set(all_models))
    if missing:
        raise ConfigError(f"data.objects: {missing} not in {data.root}/models_info.json")
    models = {obj_id: all_models[obj_id] for obj_id in obj_ids}
    label_map = label_map_from_obj_ids(obj_ids)
    if len(label_map) != config.model.num_classes:
        raise ConfigError(
            f"model.num_classes={config.model.num_classes} but the data has {len(label_map)} object classes "
            "(set model.num_classes and model.class_names, or data.objects)"
        )
    records = []
    for split in data.train_splits:
        records += [
            r
            for r in dataset.records(split, min_visib_fract=data.min_visib_fract, keep_empty=False)
            if any(inst.obj_id in label_map for inst in r.instances)
        ]
    if data.max_train_images:
        records = records[: data.max_train_images]
    if not records:
        raise DatasetError(data.root, f"no training images with objects in splits {list(data.train_splits)}")
    augment = AugmentConfig() if data.augment else AugmentConfig(enabled=False)
    train = PoseDataset(records, models, config.model, augment=augment, label_map=label_map, seed=config.seed)
    val, val_records = None, []
    if data.val_split:
        # Evaluation keeps every instance (the metric decides what counts), like `tinypose eval`.
        val_records = dataset.records(data.val_split, min_visib_fract=-1.0, keep_empty=False)
        val_records = [r for r in val_records if any(i.obj_id in label_map for i in r.instances)]
        if data.max_val_images:
            val_records = val_records[: data.max_val_images]
        val = PoseDataset(
            val_records, models, config.model, augment=None, label_map=label_map, seed=config.seed
        )
    return DataBundle(train, val, val_records, models, label_map)


def resize_batch(
    images: torch.Tensor, intrinsics: torch.Tensor, targets: list[dict], size: int
) -> tuple[torch.Tensor, torch.Tensor, list[dict]]:
    """Resize a batch to size x size (multi-scale training); K and the canonical-depth target follow.

    Normalised boxes and centres are unchanged by a resize; K' = diag(sx, sy, 1) K under the continuous pixel
    convention, and log canonical depth shifts by -log(sqrt(sx sy)) since the focal length scales so.
    """
    height, width = images.shape[-2:]
    if (height, width) == (size, size):
        return images, intrinsics, targets
    sx, sy = size / width, size / height
    images = F.interpolate(images, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    scale = intrinsics.new_tensor([[sx, 0.0, 0.0], [0.0, sy, 0.0], [0.0, 0.0, 1.0]])
    shift = 0.5 * math.log(sx * sy)
    targets = [{**t, "log_depth": t["log_depth"] - shift} for t in targets]
    return images, scale @ intrinsics, targets


def step_input_size(config: TrainConfig, step: int) -> int | None:
    """The square input size of an optimiser step (the same on every process), None for the model's own."""
    if not config.sizes:
        return None
    return random.Random(config.seed * 1_000_003 + step).choice(config.sizes)


def _to_device(targets: list[dict], device: torch.device) -> list[dict]:
    return [{k: v.to(device, non_blocking=True) for k, v in t.items()} for t in targets]


# ----------------------------------------------------------------------------------------------------------
# Validation


@torch.no_grad()
def validate(
    model: torch.nn.Module, bundle: DataBundle, config: TrainConfig, device: torch.device
) -> dict[str, float]:
    """ADD-S and ADD(-S) AUC (percent) on the validation split, scored by `training.evaluation`."""
    from training.data import collate
    from training.evaluation.evaluate import EvaluationConfig, evaluate_predictions
    from training.evaluation.results_csv import Prediction

    model.eval()
    class_to_obj = {index: obj_id for obj_id, index in bundle.label_map.items()}
    loader = torch.utils.data.DataLoader(
        bundle.val, batch_size=config.batch_size, shuffle=False, collate_fn=collate, num_workers=0
    )
    predictions: list[Prediction] = []
    for images, intrinsics, _, metas in loader:
        outputs = model(images.to(device), intrinsics.to(device))
        decoded = postprocess(outputs, tuple(images.shape[-2:]), config.model.num_select)
        decoded = {k: v.float().cpu().numpy() for k, v in decoded.items()}
        for b, meta in enumerate(metas):
            for k in range(decoded["scores"].shape[1]):
                predictions.append(
                    Prediction(
                        scene_id=meta["scene_id"],
                        im_id=meta["im_id"],
                        obj_id=class_to_obj[int(decoded["labels"][b, k])],
                        score=float(decoded["scores"][b, k]),
                        R=decoded["rotations"][b, k].astype(np.float64),
                        t_m=decoded["translations"][b, k].astype(np.float64),
                    )
                )
    result = evaluate_predictions(
        bundle.val_records, bundle.models, predictions, EvaluationConfig(bop=False, points="samples")
    )
    return {
        "val_auc_adds": result.auc_adds.mean,
        "val_auc_adds_pooled": result.auc_adds.pooled,
        "val_auc_add_s": result.auc_add_s.mean,
    }


# ----------------------------------------------------------------------------------------------------------
# Initial weights and checkpoints


def initialise_weights(model: torch.nn.Module, config: TrainConfig) -> str:
    """Apply `init`; returns a one-line report."""
    init = config.init
    if init.kind == "scratch":
        return "initialised from scratch"
    if init.kind in ("caev2", "lwdetr"):
        from model.lwdetr_import import import_checkpoint

        return import_checkpoint(init.path, model).summary()
    checkpoint = read_checkpoint(init.path)
    target = model.state_dict()
    reinitialised = reinterpreted_keys(checkpoint.config, model.config, target)
    source = dict(checkpoint.state_dict)
    if checkpoint.config.num_queries == model.config.num_queries:
        shared_groups = min(checkpoint.config.group_detr, model.config.group_detr)
        source.update(group_query_tensors(source, target, shared_groups * model.config.num_queries))
    usable = {
        k: v
        for k, v in source.items()
        if k in target and v.shape == target[k].shape and k not in reinitialised
    }
    model.load_state_dict(usable, strict=False)
    report = f"fine-tuning from {init.path}: loaded {len(usable)} of {len(target)} tensors"
    if model.config.group_detr > checkpoint.config.group_detr and all(k in usable for k in QUERY_TABLES):
        first, last = checkpoint.config.group_detr, model.config.group_detr - 1
        groups = f"group {first} starts" if first == last else f"groups {first}-{last} start"
        report += f" (query {groups} fresh: the checkpoint has {checkpoint.config.group_detr})"
    if reinitialised:
        report += f" (kept fresh: {', '.join(sorted(reinitialised))}: the depth parametrisation changed)"
    return report


def group_query_tensors(
    source: dict[str, torch.Tensor], target: dict[str, torch.Tensor], shared_rows: int
) -> dict[str, torch.Tensor]:
    """The source's query embeddings resized to the target's group count.

    An inference checkpoint keeps only query group 0 (all that inference runs), a training one all of its
    groups. Fine-tuning across group counts keeps the groups both have, so group 0, the one that is
    exported, starts as trained; groups the source lacks keep their fresh initialisation, as in group DETR
    (copies of group 0 would stay identical to it: nothing in training tells the groups apart).
    """
    resized = {}
    for key in QUERY_TABLES:
        if key not in source or source[key].shape[1:] != target[key].shape[1:]:
            continue
        tensor = target[key].clone()
        tensor[:shared_rows] = source[key][:shared_rows]
        resized[key] = tensor
    return resized


def reinterpreted_keys(source: ModelConfig, target: ModelConfig, state_dict: dict) -> set[str]:
    """Tensors of the source whose output means something else in the target, so they are not loaded.

    Switching `pose.depth_from_box` changes what the depth head's last layer predicts (log depth or log
    size): its weights would be wrong by the log of the box size, so that layer starts afresh while the
    rest of the depth head (its features) is kept.
    """
    if source.pose.depth_from_box == target.pose.depth_from_box:
        return set()
    prefix = "pose_heads.depth_embed.layers."
    last = max(int(k[len(prefix) :].split(".")[0]) for k in state_dict if k.startswith(prefix))
    return {k for k in state_dict if k.startswith(f"{prefix}{last}.")}


def atomic_save(data: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(data, tmp)
    os.replace(tmp, path)


@dataclass
class TrainState:
    """Where the run is; saved in last.pt so that `--resume` continues exactly."""

    epoch: int = 0  # the epoch in progress
    step: int = 0  # optimiser steps done
    batches_in_epoch: int = 0  # micro-batches of `epoch` already consumed
    best_metric: float = -math.inf
    history: list[dict[str, Any]] = field(default_factory=list)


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
        if resume_data:
            self._restore(resume_data)
        self.writer = None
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
        obj_ids = sorted(self.bundle.label_map, key=self.bundle.label_map.__getitem__)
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
        )

    # -- training -------------------------------------------------------------------------------------------

    def fit(self) -> Path:
        cfg = self.config
        if self.dist.is_main:
            print(
                f"tinypose train: {self.run_dir} | {self.init_report} | {self.total_steps} steps", flush=True
            )
        while self.state.epoch < cfg.epochs:
            self.train_epoch()
            self.state.epoch += 1
            self.state.batches_in_epoch = 0
            self.end_epoch()
        if self.writer:
            self.writer.close()
        if self.dist.enabled:
            dist.barrier()
        return self.run_dir

    def train_epoch(self) -> None:
        from tqdm import tqdm

        cfg = self.config
        epoch = self.state.epoch
        self.sampler.set_epoch(epoch)
        self.bundle.train.set_epoch(epoch)
        first_step = self.state.batches_in_epoch // cfg.accumulate
        self.skip_sampler.skip = self.state.batches_in_epoch * cfg.batch_size
        batches = iter(self.loader)
        self.ddp.train()
        sums: dict[str, float] = {}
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
            images_seen += cfg.batch_size * cfg.accumulate * self.dist.world_size
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            rate = images_seen / max(time.perf_counter() - start, 1e-9)
            progress.set_postfix(
                loss=f"{terms['loss']:.3f}", adds=f"{terms.get('adds', 0):.4f}", img_s=f"{rate:.1f}"
            )
            if self.writer and self.state.step % cfg.log_every == 0:
                for k, v in terms.items():
                    self.writer.add_scalar(f"train/{k}", v, self.state.step)
                self.writer.add_scalar("train/lr", cfg.optim.lr * factor, self.state.step)
            if cfg.checkpoint_every_steps and self.state.step % cfg.checkpoint_every_steps == 0:
                self.save_last()
        steps_done = max(1, self.steps_per_epoch - first_step)
        self._epoch_means = {k: v / steps_done for k, v in sums.items()}
        self._epoch_rate = images_seen / max(time.perf_counter() - start, 1e-9)

    def train_step(self, batches: Iterator) -> dict[str, float]:
        cfg = self.config
        size = step_input_size(cfg, self.state.step)
        logged: dict[str, float] = {}
        for micro in range(cfg.accumulate):
            images, intrinsics, targets, _ = next(batches)
            if size is not None:
                images, intrinsics, targets = resize_batch(images, intrinsics, targets, size)
            images, intrinsics = images.to(self.device, non_blocking=True), intrinsics.to(self.device)
            targets = _to_device(targets, self.device)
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
        if self.dist.enabled:
            dist.barrier()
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
            write_results(self.run_dir, self.state.history)
            if self.writer:
                for k, v in {**self._epoch_means, **metrics}.items():
                    self.writer.add_scalar(f"epoch/{k}", v, self.state.epoch)
                self.writer.flush()


def write_results(run_dir: Path, history: list[dict[str, Any]]) -> None:
    """results.csv (one row per epoch, every key that any row has) and results.png."""
    columns: list[str] = []
    for row in history:
        columns += [k for k in row if k not in columns]
    tmp = run_dir / "results.csv.tmp"
    with tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(history)
    os.replace(tmp, run_dir / "results.csv")
    plot_results(run_dir, history, columns)


def plot_results(run_dir: Path, history: list[dict[str, Any]], columns: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [c for c in columns if c not in ("epoch", "step", "time")]
    cols = 4
    rows = max(1, math.ceil(len(shown) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    epochs = [row["epoch"] for row in history]
    for ax, name in zip(axes.flat, shown, strict=False):
        ax.plot(epochs, [row.get(name, float("nan")) for row in history], marker=".")
        ax.set_title(name, fontsize=9)
    for ax in list(axes.flat)[len(shown) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(run_dir / "results.png", dpi=80)
    plt.close(fig)


def train(config: TrainConfig, resume: bool = False, resume_overrides: tuple[str, ...] = ()) -> Path:
    """Train (or resume) a run; returns its folder."""
    return Trainer(config, resume=resume, resume_overrides=resume_overrides).fit()
