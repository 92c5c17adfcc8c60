"""Per-image pose predictions from our checkpoint (torch), an exported ONNX engine or a BOP result CSV.

All three give `results_csv.Prediction`s (metres, model->camera, BOP object ids). The network's class index
c maps to the c-th smallest object id of the dataset, the label map training uses
(`training.data.label_map_from_obj_ids`), unless the checkpoint metadata carries `obj_ids`.

The network sees the letterboxed frame (`model.camera.letterbox`); a letterbox only rescales and shifts the
pixels, so the predicted R and t (camera frame of the input K') are the pose in the original camera too.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from model.errors import CheckpointError
from model.image_tensor import to_network_tensor
from model.onnx_contract import parse_metadata
from training.data import read_rgb
from training.evaluation.results_csv import Prediction, read_results

# A predictor maps (RGB uint8 (H, W, 3), K (3, 3)) to a list of (obj_id, score, R, t_m).
Detections = list[tuple[int, float, np.ndarray, np.ndarray]]


def _to_detections(
    scores: np.ndarray, labels: np.ndarray, rotations: np.ndarray, translations: np.ndarray,
    obj_ids: Sequence[int], min_score: float,
) -> Detections:  # fmt: skip
    detections = []
    for score, label, R, t in zip(scores, labels, rotations, translations, strict=True):
        if score < min_score or not 0 <= int(label) < len(obj_ids):
            continue
        detections.append((int(obj_ids[int(label)]), float(score), np.asarray(R, np.float64),
                           np.asarray(t, np.float64)))  # fmt: skip
    return detections


class OnnxPredictor:
    """Runs an exported engine with onnxruntime, using the I/O contract of docs/architecture.md."""

    def __init__(self, path: str | Path, obj_ids: Sequence[int], min_score: float = 0.0) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise CheckpointError(self.path, "no such ONNX file")
        try:
            self.session = ort.InferenceSession(str(self.path), providers=["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own exception types for corrupt graphs
            raise CheckpointError(self.path, f"cannot load ONNX model: {err}") from None
        # The metadata as the service reads and validates it (the engine contract's one reader).
        meta = parse_metadata(self.session.get_modelmeta().custom_metadata_map, self.path)
        self.input_hw = meta.input_hw
        self.mean, self.std = list(meta.image_mean), list(meta.image_std)
        # The engine's own class -> object id map (written by `tinypose export`) wins over the dataset's.
        self.obj_ids = list(meta.obj_ids) if meta.obj_ids is not None else list(obj_ids)
        self.min_score = min_score

    def __call__(self, image: np.ndarray, K: np.ndarray) -> Detections:
        from model.camera import letterbox

        boxed = letterbox(image, K, self.input_hw)
        feeds = {
            "images": to_network_tensor(boxed.image, self.mean, self.std)[None],
            "intrinsics": boxed.intrinsics.astype(np.float32)[None],
        }
        outputs = dict(
            zip([o.name for o in self.session.get_outputs()], self.session.run(None, feeds), strict=True)
        )
        return _to_detections(outputs["scores"][0], outputs["labels"][0], outputs["rotations"][0],
                              outputs["translations"][0], self.obj_ids, self.min_score)  # fmt: skip


class TorchPredictor:
    """Runs one of our checkpoints in PyTorch (model.checkpoint.load_model + model.postprocess)."""

    def __init__(
        self,
        weights: str | Path,
        obj_ids: Sequence[int] | None = None,
        min_score: float = 0.0,
        device: str = "cpu",
        ema: bool = False,
    ) -> None:
        import torch

        from model.checkpoint import load_model

        self.torch = torch
        self.model, checkpoint = load_model(weights, ema=ema)
        self.device = torch.device(device)
        self.model.to(self.device)
        self.config = checkpoint.config
        stored = checkpoint.metadata.get("obj_ids")
        self.obj_ids = [int(i) for i in stored] if stored else list(obj_ids or [])
        if not self.obj_ids:
            raise CheckpointError(weights, "no object ids: pass the dataset's or store metadata['obj_ids']")
        self.min_score = min_score

    def __call__(self, image: np.ndarray, K: np.ndarray) -> Detections:
        from model.camera import letterbox

        torch = self.torch
        hw = (self.config.input_height, self.config.input_width)
        boxed = letterbox(image, K, hw)
        tensor = to_network_tensor(boxed.image, self.config.image_mean, self.config.image_std)
        images = torch.from_numpy(tensor[None])
        intrinsics = torch.from_numpy(boxed.intrinsics.astype(np.float32)[None])
        with torch.no_grad():
            outputs = self.model(images.to(self.device), intrinsics.to(self.device))
            return decode_outputs(outputs, hw, self.config.num_select, self.obj_ids, self.min_score)[0]


def decode_outputs(
    outputs: dict, input_hw: tuple[int, int], num_select: int, obj_ids: Sequence[int], min_score: float = 0.0
) -> list[Detections]:
    """The network's raw outputs for a batch -> each image's detections (`model.postprocess`, top `num_select`
    over queries and classes; class index c is object `obj_ids[c]`). Used by the predictors and by training's
    validation."""
    from model.postprocess import postprocess

    result = postprocess(outputs, input_hw, num_select)
    result = {k: v.detach().cpu().double().numpy() for k, v in result.items()}
    scores, labels = result["scores"], result["labels"].astype(np.int64)
    rotations, translations = result["rotations"], result["translations"]
    return [
        _to_detections(scores[b], labels[b], rotations[b], translations[b], obj_ids, min_score)
        for b in range(scores.shape[0])
    ]


def predict_records(
    predictor: Callable[[np.ndarray, np.ndarray], Detections],
    records: Iterable[Any],
    progress: Callable[[Iterable], Iterable] | None = None,
) -> list[Prediction]:
    """Run a predictor on every record's RGB image; `time_s` is the wall time of that image."""
    predictions = []
    items = progress(records) if progress else records
    for record in items:
        image = read_rgb(record.rgb_path)
        start = time.perf_counter()
        detections = predictor(image, record.K)
        elapsed = time.perf_counter() - start
        predictions += [
            Prediction(record.scene_id, record.im_id, obj_id, score, R, t, elapsed)
            for obj_id, score, R, t in detections
        ]
    return predictions


def csv_predictions(path: str | Path, records: Iterable[Any] | None = None) -> list[Prediction]:
    """A result CSV's predictions, restricted to the given records' images when given."""
    predictions = read_results(path)
    if records is None:
        return predictions
    wanted = {(r.scene_id, r.im_id) for r in records}
    return [p for p in predictions if (p.scene_id, p.im_id) in wanted]
