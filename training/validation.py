"""Validation during training: the evaluated weights on the validation split, scored by `training.evaluation`.

The batches are the letterboxed validation images (`PoseDataset` without augmentation, like the service),
decoded by the evaluation's own `predictors.decode_outputs`, so a run's validation AUC is what `tinypose eval`
of the same weights reports on that split.
"""

from __future__ import annotations

import torch

from training.config import TrainConfig
from training.train_data import DataBundle


@torch.no_grad()
def validate(
    model: torch.nn.Module, bundle: DataBundle, config: TrainConfig, device: torch.device
) -> dict[str, float]:
    """ADD-S and ADD(-S) AUC (percent) on the validation split, scored by `training.evaluation`."""
    from training.data import collate
    from training.evaluation.evaluate import EvaluationConfig, evaluate_predictions
    from training.evaluation.predictors import decode_outputs
    from training.evaluation.results_csv import Prediction

    model.eval()
    loader = torch.utils.data.DataLoader(
        bundle.val, batch_size=config.batch_size, shuffle=False, collate_fn=collate, num_workers=0
    )
    predictions: list[Prediction] = []
    for images, intrinsics, _, metas in loader:
        outputs = model(images.to(device), intrinsics.to(device))
        detections = decode_outputs(
            outputs, tuple(images.shape[-2:]), config.model.num_select, bundle.obj_ids
        )
        for meta, found in zip(metas, detections, strict=True):
            predictions += [
                Prediction(meta["scene_id"], meta["im_id"], obj_id, score, R, t_m)
                for obj_id, score, R, t_m in found
            ]
    result = evaluate_predictions(
        bundle.val_records, bundle.models, predictions, EvaluationConfig(bop=False, points="samples")
    )
    return {
        "val_auc_adds": result.auc_adds.mean,
        "val_auc_adds_pooled": result.auc_adds.pooled,
        "val_auc_add_s": result.auc_add_s.mean,
    }
