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
from model.image_tensor import to_network_tensor
from service.inputs import parse_intrinsics
from service.preprocessing import (
    ImageHeader,
    decode_image,
    jpeg_reduction,
    normalise_into,
    prepare_frame,
    read_image_header,
)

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


# The service's own letterbox and normalisation give the training functions' values bit for bit.


@pytest.mark.parametrize(
    ("image_hw", "input_hw"),
    [
        ((480, 640), (640, 640)),  # fits at scale 1: the padded copy
        ((480, 640), (512, 640)),
        ((240, 320), (256, 320)),  # a reduced 640x480 decode into the bundled engine
        ((481, 641), (640, 640)),  # upscale: resampled
        ((960, 1280), (512, 640)),  # downscale: area resize and pad
        ((300, 200), (256, 320)),  # portrait into landscape
    ],
)
def test_prepare_frame_equals_letterbox_and_to_network_tensor(image_hw, input_hw) -> None:
    rng = np.random.default_rng(7)
    image = rng.integers(0, 256, (*image_hw, 3), dtype=np.uint8)
    K = np.array([[500.0, 0.0, image_hw[1] / 2], [0.0, 480.0, image_hw[0] / 2], [0.0, 0.0, 1.0]])
    reference = camera.letterbox(image, K, input_hw)
    expected = to_network_tensor(reference.image, MEAN, STD)[None]
    frame = prepare_frame(image, K, input_hw, MEAN, STD)
    np.testing.assert_array_equal(frame.letterboxed.image, reference.image)
    np.testing.assert_array_equal(frame.letterboxed.transform, reference.transform)
    np.testing.assert_array_equal(frame.intrinsics[0], reference.intrinsics.astype(np.float32))
    assert frame.tensor.shape == (1, 3, *input_hw) and frame.tensor.flags.c_contiguous
    np.testing.assert_array_equal(frame.tensor.view(np.uint32), expected.view(np.uint32))  # bit for bit


def test_normalise_into_checks_its_output() -> None:
    image = np.zeros((4, 6, 3), np.uint8)
    with pytest.raises(ValueError, match="float32"):
        normalise_into(image, MEAN, STD, np.empty((3, 4, 5), np.float32))
    with pytest.raises(ValueError, match="float32"):
        normalise_into(image, MEAN, STD, np.empty((3, 4, 6), np.float64))


def _encoded(image: np.ndarray, extension: str) -> bytes:
    return cv2.imencode(extension, image)[1].tobytes()


@pytest.mark.parametrize(
    ("extension", "channels"),
    [(".jpg", 1), (".jpg", 3), (".png", 1), (".png", 3), (".png", 4), (".bmp", 1), (".bmp", 3), (".webp", 3),
     (".webp", 4)],
)  # fmt: skip
def test_decode_gives_the_pixels_of_a_bgr_decode(extension: str, channels: int) -> None:
    rng = np.random.default_rng(3)
    image = cv2.GaussianBlur(rng.integers(0, 256, (48, 64, channels), dtype=np.uint8), (0, 0), 2)
    data = _encoded(image.reshape(48, 64, channels), extension)
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(decode_image(data, 10**6), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


@pytest.mark.parametrize("reduction", [2, 4, 8])
def test_reduced_decode_gives_the_pixels_of_a_reduced_bgr_decode(reduction: int) -> None:
    data = SAMPLE.read_bytes()
    flag = getattr(cv2, f"IMREAD_REDUCED_COLOR_{reduction}")
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    np.testing.assert_array_equal(decode_image(data, 10**8, reduction), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
