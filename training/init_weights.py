"""Where a run's weights start (`init` of the config): scratch, a CAEv2 encoder, an official LW-DETR
checkpoint (`model.lwdetr_import`) or one of our checkpoints (`model.checkpoint.load_for_fine_tuning`)."""

from __future__ import annotations

import torch

from training.config import TrainConfig


def initialise_weights(model: torch.nn.Module, config: TrainConfig) -> str:
    """Apply `init`; returns a one-line report."""
    init = config.init
    if init.kind == "scratch":
        return "initialised from scratch"
    if init.kind in ("caev2", "lwdetr"):
        from model.lwdetr_import import import_checkpoint

        return import_checkpoint(init.path, model).summary()
    from model.checkpoint import load_for_fine_tuning, read_checkpoint

    return load_for_fine_tuning(model, read_checkpoint(init.path), init.path)
