"""Typed training configuration: YAML file + `key=value` overrides -> a frozen `TrainConfig`.

Every section is a dataclass; unknown keys, in the file or in an override, raise `ConfigError` naming the
dotted key, so a typo never trains silently with a default. Overrides use dotted paths into the YAML tree
(`optim.lr=2e-4`, `model.group_detr=3`, `data.train_splits=[train_synt,train_pbr]`), their values parsed as
YAML and then converted to the field's type. The `model` section is a `ModelConfig`: a `preset` name
(default `tiny`) plus any of its fields, nested ones included (`model.encoder.depth=2`). A section with an
`enabled` switch (`data.augment`, `ema`) may also be given as just `true` or `false`, which sets the switch
and leaves the rest at its defaults (`data.augment: false`, then `data.augment.geometric.p=0.5` still works).
The tree becomes the typed config through `model.typed_config`, the converter of every config.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from model.config import ModelConfig, preset
from model.errors import ConfigError
from model.typed_config import deep_merge, from_mapping, to_mapping
from training.augment import AugmentConfig
from training.losses import LossConfig
from training.matcher import MatcherConfig

INIT_KINDS = ("scratch", "caev2", "lwdetr", "checkpoint")
SCHEDULES = ("constant", "cosine")


@dataclass(frozen=True)
class InitConfig:
    """Where the weights start: scratch, a CAEv2 encoder, an official LW-DETR or one of our checkpoints."""

    kind: str = "scratch"
    path: str = ""


@dataclass(frozen=True)
class DataConfig:
    """A BOP dataset root, the splits to train and validate on, and which objects are classes."""

    root: str = "data/ycbv"
    train_splits: tuple[str, ...] = ("train_synt",)
    val_split: str = ""  # empty: no validation (best.pt then follows the training loss)
    objects: tuple[int, ...] = ()  # BOP object ids trained as classes 0..C-1; empty: all of the dataset
    max_train_images: int = 0  # 0: all
    max_val_images: int = 0
    min_visib_fract: float = 0.1
    num_points: int = 512
    # The training augmentation (training/augment.py): true, false, or a mapping of AugmentConfig fields
    # (`{photometric: {p_jpeg: 0.0}, geometric: {scale: [0.8, 1.25]}}`).
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    workers: int = 2


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with LW-DETR's parameter groups and a constant or warm-up + cosine learning rate."""

    lr: float = 1e-4
    lr_encoder: float = 1.5e-4
    layer_decay: float = 0.8  # ViT layer-wise decay: block i gets lr_encoder * decay^(depth - i)
    component_decay: float = 0.7  # the ViT's lr is further multiplied by its square (LW-DETR)
    decoder_lr_factor: float = 0.7
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    clip_max_norm: float = 0.1
    schedule: str = "constant"
    warmup_steps: int = 0
    min_lr_ratio: float = 0.01  # cosine floor, as a fraction of each group's lr
    # DETR's lr_drop, counted in optimiser steps: from this step on every group's lr is multiplied by
    # lr_drop_factor (0: never). Settable on `--resume`, so a constant-rate run can be finished with a drop.
    lr_drop_step: int = 0
    lr_drop_factor: float = 0.1


@dataclass(frozen=True)
class EMAConfig:
    enabled: bool = True
    decay: float = 0.9997
    tau: float = 0.0  # > 0: the decay ramps up as decay * (1 - exp(-updates / tau)), for short runs


@dataclass(frozen=True)
class TrainConfig:
    name: str = "run"
    runs_dir: str = "runs"
    seed: int = 0
    epochs: int = 1
    batch_size: int = 4  # per process
    accumulate: int = 1  # micro-batches per optimiser step
    sizes: tuple[int, ...] = ()  # multi-scale square input sizes (multiples of 64); empty: the model's size
    max_steps_per_epoch: int = 0  # 0: the whole dataset each epoch
    amp: bool = True  # mixed precision, CUDA only
    device: str = "auto"
    sync_bn: bool = True  # under DDP on CUDA
    val_every: int = 1  # epochs
    checkpoint_every_steps: int = 0  # also write last.pt inside an epoch (0: at epoch ends only)
    # > 0: stop after the optimiser step that passes this many seconds of training in this process, with
    # last.pt written, so that a job with a wall-clock budget (a rented GPU, a batch queue) ends cleanly and
    # `--resume` continues it. 0: no limit.
    time_limit_s: float = 0.0
    log_every: int = 10  # optimiser steps between TensorBoard points
    model: ModelConfig = field(default_factory=ModelConfig)
    init: InitConfig = field(default_factory=InitConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    ema: EMAConfig = field(default_factory=EMAConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    matcher: MatcherConfig = field(default_factory=MatcherConfig)

    def __post_init__(self) -> None:
        for side in self.sizes:
            if side <= 0 or side % 64:
                raise ConfigError(f"sizes: {side} is not a positive multiple of 64")
        if self.init.kind not in INIT_KINDS:
            raise ConfigError(f"init.kind: {self.init.kind!r} is not one of {', '.join(INIT_KINDS)}")
        if self.init.kind != "scratch" and not self.init.path:
            raise ConfigError(f"init.path is required for init.kind={self.init.kind}")
        if self.optim.schedule not in SCHEDULES:
            raise ConfigError(f"optim.schedule: {self.optim.schedule!r} is not one of {', '.join(SCHEDULES)}")
        if self.optim.lr_drop_step < 0 or not 0 < self.optim.lr_drop_factor <= 1:
            raise ConfigError("optim.lr_drop_step must be >= 0 and optim.lr_drop_factor in (0, 1]")
        if self.time_limit_s < 0:
            raise ConfigError("time_limit_s must be >= 0 (0: no limit)")
        for name in ("epochs", "batch_size", "accumulate", "val_every", "log_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """Read a YAML file (or start from the defaults), apply `key=value` overrides, build the typed config."""
    data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            loaded = yaml.safe_load(path.read_text())
        except yaml.YAMLError as err:
            raise ConfigError(f"{path}: not valid YAML ({err})") from err
        if loaded is not None and not isinstance(loaded, dict):
            raise ConfigError(f"{path}: the top level must be a mapping")
        data = loaded or {}
    for override in overrides:
        apply_override(data, override)
    return config_from_dict(data)


# What `--resume` may change: how long and at what rate the run goes on, where it lives, how it logs.
# Anything else (the model, the data, the losses, the batch) would make the resumed run another run.
RESUMABLE_KEYS = frozenset(
    {
        "name", "runs_dir", "device", "epochs", "val_every", "checkpoint_every_steps", "log_every",
        "time_limit_s",
        "data.root", "data.workers", "optim.lr_drop_step", "optim.lr_drop_factor", "ema.decay", "ema.tau",
    }
)  # fmt: skip


def resumed_config(
    saved: dict[str, Any], overrides: list[str] | tuple[str, ...]
) -> tuple[TrainConfig, list[str]]:
    """The saved run's config with `overrides` applied; returns it and the dotted keys that changed.

    Overrides that restate a saved value are accepted (so the original command line plus `--resume`
    works); changing a key outside `RESUMABLE_KEYS` raises `ConfigError` naming it.
    """
    before = config_from_dict(saved)
    data = copy.deepcopy(saved)
    for override in overrides:
        apply_override(data, override)
    after = config_from_dict(data)
    old_values = _flatten(before.to_dict())
    changed = sorted(key for key, value in _flatten(after.to_dict()).items() if old_values.get(key) != value)
    frozen = [key for key in changed if key not in RESUMABLE_KEYS]
    if frozen:
        raise ConfigError(
            f"--resume cannot change {', '.join(frozen)} (start a new run with init.kind=checkpoint "
            f"instead); it may change {', '.join(sorted(RESUMABLE_KEYS))}"
        )
    return after, changed


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def apply_override(data: dict[str, Any], override: str) -> None:
    """Set `a.b.c=value` in a nested dict (the value parsed as YAML)."""
    key, sep, text = override.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override {override!r} is not of the form key=value")
    parts = key.strip().split(".")
    node = data
    for part in parts[:-1]:
        if isinstance(node.get(part), bool):  # a switched section given as true/false
            node[part] = {"enabled": node[part]}
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"override {override!r}: {part} is not a section")
    try:
        node[parts[-1]] = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        node[parts[-1]] = text


def config_from_dict(data: Mapping[str, Any]) -> TrainConfig:
    """The typed config of a YAML tree or of a run's saved `train_config`."""
    return from_mapping(TrainConfig, data, builders={ModelConfig: _model_config})


def _model_config(value: Any, key: str) -> ModelConfig:
    """The `model` section: a `preset` name (default tiny) and the fields that differ from it."""
    if isinstance(value, ModelConfig):
        return value
    if not isinstance(value, Mapping):
        raise ConfigError(f"{key}: expected a mapping, got {type(value).__name__}")
    changes = dict(value)
    base = preset(str(changes.pop("preset", "tiny"))).to_dict()
    return from_mapping(ModelConfig, deep_merge(base, changes), path=key)
