"""The service's request pipeline in-process, without HTTP: for `tinypose predict --model`, the evaluation of
served answers and the raw-vs-service benchmarks.

The same stages as the app (`service/routers/predict.py`): decode and letterbox (`preprocessing`), the
engine (called directly here, through the scheduler there), then `response`.
"""

from __future__ import annotations

import time
import uuid

import numpy as np

from service.engine import Engine
from service.inputs import PredictOptions
from service.preprocessing import decode_and_prepare
from service.response import build_detections, predict_response
from service.schemas import PredictResponse


class LocalPredictor:
    """The service pipeline in-process (no HTTP): decode, preprocess, engine, postprocess."""

    def __init__(self, engine: Engine, max_pixels: int = 40_000_000, fast_jpeg_decode: bool = True) -> None:
        self.engine = engine
        self.max_pixels = max_pixels
        self.fast_jpeg_decode = fast_jpeg_decode

    def predict(
        self, image_bytes: bytes, K: np.ndarray, options: PredictOptions | None = None
    ) -> PredictResponse:
        options = options or PredictOptions()
        meta = self.engine.metadata
        started = time.perf_counter()
        decoded = decode_and_prepare(
            image_bytes, K, False, meta.input_hw, meta.image_mean, meta.image_std, self.max_pixels,
            self.fast_jpeg_decode,
        )  # fmt: skip
        frame, size = decoded.frame, (decoded.header.height, decoded.header.width)
        prepared = time.perf_counter()
        outputs = self.engine.run(frame.tensor, frame.intrinsics)
        inferred = time.perf_counter()
        detections = build_detections(outputs, frame, K, size, options, meta)
        finished = time.perf_counter()
        return predict_response(
            uuid.uuid4().hex, meta, decoded, detections, queue_ms=0.0,
            inference_ms=(inferred - prepared) * 1e3, postprocess_ms=(finished - inferred) * 1e3,
            total_ms=(finished - started) * 1e3,
        )  # fmt: skip
