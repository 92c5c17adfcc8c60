"""Decoding and letterboxing in the service: the reduced-size JPEG path equals the full path's geometry.

The service decodes a JPEG at 1/r of its size (libjpeg's DCT scaling) when the engine input is at least r
times smaller. These tests pin that the transform and K are exactly those of a full decode, that pixels
stay within a fraction of a grey level, and that the bundled engine's answers do not move.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from model import camera
from service.inputs import parse_intrinsics
from service.preprocessing import ImageHeader, decode_image, jpeg_reduction, prepare_frame, read_image_header

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "examples" / "sample_frame.jpg"
MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


@pytest.mark.parametrize(
    ("fmt", "width", "height", "input_hw", "expected"),
    [
        ("jpeg", 640, 480, (256, 320), 2),  # exactly half: the bundled engine's case
        ("jpeg", 640, 480, (480, 640), 1),  # the network wants every pixel
        ("jpeg", 640, 480, (512, 640), 1),  # would need an upscale after the reduction
        ("jpeg", 1280, 960, (256, 320), 4),
        ("jpeg", 5120, 3840, (256, 320), 8),
        ("jpeg", 641, 480, (256, 320), 1),  # odd width: no exact 1/2 image
        ("png", 640, 480, (256, 320), 1),  # only libjpeg scales while decoding
    ],
)
def test_reduction_is_the_largest_exact_downscale(fmt, width, height, input_hw, expected) -> None:
    header = ImageHeader(fmt, width, height)
    assert jpeg_reduction(header, input_hw) == expected


def test_reduced_decode_matches_full_decode_and_area_resize() -> None:
    data = SAMPLE.read_bytes()
    full = decode_image(data, 10**8)
    half = decode_image(data, 10**8, reduction=2)
    assert half.shape == (full.shape[0] // 2, full.shape[1] // 2, 3)
    area = cv2.resize(full, (half.shape[1], half.shape[0]), interpolation=cv2.INTER_AREA)
    assert np.abs(area.astype(int) - half.astype(int)).mean() < 1.0  # grey levels


def test_reduction_is_refused_for_non_jpeg() -> None:
    png = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))[1].tobytes()
    with pytest.raises(ValueError, match="JPEG only"):
        decode_image(png, 10**8, reduction=2)


def test_reduced_frame_has_the_full_frames_geometry() -> None:
    data = SAMPLE.read_bytes()
    K = np.array(json.loads(SAMPLE.with_suffix(".json").read_text())["K"])
    full = prepare_frame(decode_image(data, 10**8), K, (256, 320), MEAN, STD)
    fast = prepare_frame(decode_image(data, 10**8, 2), K, (256, 320), MEAN, STD, reduction=2)
    np.testing.assert_allclose(fast.letterboxed.transform, full.letterboxed.transform, atol=1e-12)
    np.testing.assert_allclose(fast.intrinsics, full.intrinsics, rtol=1e-6)
    assert np.abs(fast.tensor - full.tensor).mean() < 0.02  # ~ half a grey level in normalised units
    corners = np.array([[0.0, 0.0, 640.0, 480.0]])
    network = camera.transform_boxes_xyxy(corners, full.letterboxed.transform)
    np.testing.assert_allclose(fast.letterboxed.boxes_to_original(network), corners, atol=1e-9)


def test_bundled_engine_answers_the_same_through_both_paths() -> None:
    from service.engine import load_engine
    from service.pipeline import LocalPredictor, PredictOptions

    engine = load_engine(ROOT / "model/weights/tinydetr_pose_synth_ycbv.onnx", ["CPUExecutionProvider"])
    data = SAMPLE.read_bytes()
    K = parse_intrinsics(*_fx_fy_cx_cy(SAMPLE.with_suffix(".json")))
    options = PredictOptions(score_threshold=0.0, max_detections=5)
    full = LocalPredictor(engine, fast_jpeg_decode=False).predict(data, K, options)
    fast = LocalPredictor(engine, fast_jpeg_decode=True).predict(data, K, options)
    assert (fast.image.width, fast.image.height) == (full.image.width, full.image.height) == (640, 480)
    # The reduced decode differs from a full decode plus resize by about half a grey level, which moves a
    # young model's answers a little (up to 6 px and 3 % of depth on this frame's large, overlapping objects).
    # A geometry slip (K or the boxes not scaled by the reduction) would move them by half the frame.
    for reference in full.detections[:3]:
        depth = reference.translation_m[2]
        close = [
            d
            for d in fast.detections
            if d.class_id == reference.class_id
            and np.linalg.norm(np.subtract(d.translation_m, reference.translation_m)) < 0.05 * depth
            and np.abs(np.subtract(d.box_xyxy, reference.box_xyxy)).max() < 12.0
        ]
        assert close, f"no fast-path match for {reference}"


def _fx_fy_cx_cy(path: Path) -> tuple[float, float, float, float]:
    K = json.loads(path.read_text())["K"]
    return K[0][0], K[1][1], K[0][2], K[1][2]


def test_header_of_the_sample_frame() -> None:
    assert read_image_header(SAMPLE.read_bytes()) == ImageHeader("jpeg", 640, 480)
