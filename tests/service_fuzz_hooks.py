"""Schemathesis hooks for fuzzing the service: the three rules of /predict that no JSON Schema can state.

Loaded by the schemathesis CLI (SCHEMATHESIS_HOOKS=service_fuzz_hooks, with tests/ on PYTHONPATH). The
contract states every rule it can; these three depend on the bytes of the image or on the loaded model,
so the fuzzer learns them here, as schemathesis intends for rules a schema cannot express:
- an image must decode: the `binary` (multipart part) and `byte` (base64 JSON field) formats draw real
  JPEG, PNG, BMP and WebP files instead of arbitrary bytes;
- the principal point lies at most one image size outside the image, the focal lengths are 0.02 to 1000
  times the image size, and `classes` names the model's classes: a schema-valid case that breaks any of
  them is not sent as a valid one (each is a 422 that tests/test_service_app.py checks).
Negative cases pass untouched, so every check still sees every way a request can violate the schema.
"""

from __future__ import annotations

import base64
import json
import os

import cv2
import numpy as np
import schemathesis
from hypothesis import strategies as st

from service.preprocessing import FOCAL_MAX_FRACTION, FOCAL_MIN_FRACTION

WIDTH, HEIGHT = 64, 48  # every drawn image; the principal-point rule below is relative to it
CLASSES_ENV = "TINYPOSE_FUZZ_CLASSES"  # the model's class names as a JSON list (from GET /v1/model)
_EXTENSIONS = (".jpg", ".png", ".bmp", ".webp")


def _encoded(extension: str, colour: tuple[int, int, int], corner: tuple[int, int]) -> bytes:
    image = np.full((HEIGHT, WIDTH, 3), colour, np.uint8)
    far = (corner[0] + WIDTH // 4, corner[1] + HEIGHT // 4)
    cv2.rectangle(image, corner, far, (255 - colour[0], 90, 40), -1)
    ok, data = cv2.imencode(extension, image)
    assert ok, extension
    return data.tobytes()


_channel = st.integers(0, 255)
IMAGES = st.builds(
    _encoded,
    st.sampled_from(_EXTENSIONS),
    st.tuples(_channel, _channel, _channel),
    st.tuples(st.integers(0, WIDTH - 1), st.integers(0, HEIGHT - 1)),
)
schemathesis.openapi.format("binary", IMAGES)
schemathesis.openapi.format("byte", IMAGES.map(lambda data: base64.b64encode(data).decode("ascii")))


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _principal_point_fits(cx: object, cy: object) -> bool:
    """The service's rule (PRINCIPAL_POINT_TOLERANCE = 1 image size) for the drawn image's size."""
    fits_x = not _number(cx) or -WIDTH <= cx <= 2 * WIDTH
    fits_y = not _number(cy) or -HEIGHT <= cy <= 2 * HEIGHT
    return fits_x and fits_y


def _focal_lengths_fit(fx: object, fy: object, skew: object = 0.0) -> bool:
    """The service's rule (FOCAL_MIN_FRACTION..FOCAL_MAX_FRACTION of the image size, skew at most fx)."""
    fits_x = not _number(fx) or FOCAL_MIN_FRACTION * WIDTH <= fx <= FOCAL_MAX_FRACTION * WIDTH
    fits_y = not _number(fy) or FOCAL_MIN_FRACTION * HEIGHT <= fy <= FOCAL_MAX_FRACTION * HEIGHT
    fits_skew = not (_number(skew) and _number(fx)) or abs(skew) <= fx
    return fits_x and fits_y and fits_skew


def _known_class(item: object, names: list[str]) -> bool:
    if isinstance(item, bool):
        return False
    if isinstance(item, int):
        return 0 <= item < len(names)
    if not isinstance(item, str):
        return False
    if item in names:
        return True
    digits = item.lstrip("0") or "0"
    return item.isascii() and item.isdigit() and len(digits) <= 9 and int(digits) < len(names)


def _classes_known(classes: object, names: list[str]) -> bool:
    """`classes` as the service reads it: a JSON list, or form text (a JSON list or comma-separated)."""
    if isinstance(classes, str):
        text = classes.strip()
        if not text.startswith("["):
            return all(_known_class(part.strip(), names) for part in text.split(",") if part.strip())
        try:
            classes = json.loads(text)
        except ValueError:
            return False
        if not isinstance(classes, list):
            return False
    if isinstance(classes, list):
        return all(_known_class(item, names) for item in classes)
    return True  # absent or null; any other type is a schema violation, so not a positive case


@schemathesis.hook
def filter_case(context, case) -> bool:  # noqa: ANN001 - schemathesis' HookContext and Case
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive or not isinstance(case.body, dict):
        return True
    body = case.body
    K = body.get("K")
    matrix = isinstance(K, list) and len(K) == 3 and all(isinstance(row, list) and len(row) == 3 for row in K)
    if matrix and not (
        _principal_point_fits(K[0][2], K[1][2]) and _focal_lengths_fit(K[0][0], K[1][1], K[0][1])
    ):
        return False
    if not (
        _principal_point_fits(body.get("cx"), body.get("cy"))
        and _focal_lengths_fit(body.get("fx"), body.get("fy"))
    ):
        return False
    names = os.environ.get(CLASSES_ENV)  # absent where the hooks were imported, not loaded by the fuzzer
    return names is None or _classes_known(body.get("classes"), json.loads(names))
