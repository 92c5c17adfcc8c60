"""The service's postprocessing of one frame (`service.response.build_detections`), engine outputs to the
answer's detections, and the duplicate suppression inside it (`distinct_detections`).

A frame of k detections over 6 classes (the bundled engine's k = 100) in a crowded 280 x 280 px area, at
threshold 0 so that every query reaches the postprocessing: the worst case of a real frame. Times are
per frame, median of --runs after a warm-up, in CPU time of this process (a busy machine stretches wall time,
not this).

    python benchmarks/postprocess.py [--detections 100] [--runs 300]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from model.onnx_contract import EngineMetadata
from service.engine import EngineOutputs
from service.inputs import PredictOptions
from service.preprocessing import prepare_frame
from service.response import build_detections, distinct_detections

CLASSES = tuple(f"object_{i}" for i in range(6))
DIAMETERS = (0.27, 0.12, 0.2, 0.26, 0.13, 0.23)


def crowded_frame(k: int, seed: int = 0) -> EngineOutputs:
    rng = np.random.default_rng(seed)
    corner = rng.uniform(0, 200, (k, 2))
    boxes = np.concatenate([corner, corner + rng.uniform(10, 80, (k, 2))], axis=1)
    scores = np.sort(rng.uniform(0, 1, k))[::-1]
    translations = np.concatenate([rng.uniform(-0.2, 0.2, (k, 2)), rng.uniform(0.5, 1.5, (k, 1))], axis=1)
    q = rng.normal(size=(k, 4))
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    rotations = np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)  # (k, 3, 3)
    return EngineOutputs(scores[None].astype(np.float32), rng.integers(0, len(CLASSES), (1, k)),
                         boxes[None].astype(np.float32), rotations.reshape(1, k, 3, 3).astype(np.float32),
                         translations[None].astype(np.float32))  # fmt: skip


def cpu_microseconds(fn: Callable[[], object], runs: int) -> float:
    for _ in range(20):
        fn()
    times = []
    for _ in range(runs):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return statistics.median(times) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--detections", type=int, default=100)
    parser.add_argument("--runs", type=int, default=300)
    args = parser.parse_args()
    k = args.detections
    meta = EngineMetadata("bench", "1", CLASSES, (256, 320), (0.5,) * 3, (0.25,) * 3, k, (0, 0, 0), {},
                          obj_ids=tuple(range(len(CLASSES))), diameters_m=DIAMETERS)  # fmt: skip
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    frame = prepare_frame(
        np.zeros((480, 640, 3), np.uint8), K, meta.input_hw, meta.image_mean, meta.image_std
    )
    outputs = crowded_frame(k)
    for name, options in (
        ("build_detections, duplicates suppressed", PredictOptions(score_threshold=0.0)),
        ("build_detections, suppression off", PredictOptions(score_threshold=0.0, suppress_duplicates=False)),
    ):
        kept = len(build_detections(outputs, frame, K, (480, 640), options, meta))
        cost = cpu_microseconds(
            lambda o=options: build_detections(outputs, frame, K, (480, 640), o, meta), args.runs
        )
        print(f"{name:42s} {cost:8.1f} us  ({kept} of {k} detections answered)")
    labels, boxes = outputs.labels[0], outputs.boxes[0].astype(np.float64)
    translations = outputs.translations[0].astype(np.float64)
    cost = cpu_microseconds(lambda: distinct_detections(labels, boxes, translations, DIAMETERS), args.runs)
    print(f"{'distinct_detections alone':42s} {cost:8.1f} us")
    same = np.zeros(k, dtype=np.int64)
    one_spot = np.tile([10.0, 10.0, 50.0, 50.0], (k, 1))
    cost = cpu_microseconds(lambda: distinct_detections(same, one_spot, translations, DIAMETERS), args.runs)
    print(f"{'distinct_detections, one class on one spot':42s} {cost:8.1f} us")


if __name__ == "__main__":
    main()
