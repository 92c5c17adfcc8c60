"""A request -> validated inputs: the body within its byte limit, multipart or JSON, then the intrinsics and
the options. Every mistake is a `RequestError` naming the field: 415 (content type), 413 (size), 400 (not
parseable), 422 (a field's value).

Form fields arrive as text and are read as the contract types them (numbers spelled as JSON spells them,
booleans as true/false, K and classes as JSON); a JSON body is validated by `schemas.PredictJSONRequest`
first. What depends on the image (its size, the principal point against it) is checked once its header is
read (`service/preprocessing.py`).
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import json
import math
import re
import sys
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError
from starlette.datastructures import UploadFile
from starlette.formparsers import MultiPartException
from starlette.requests import Request

from model import camera
from service import schemas
from service.errors import RequestError
from service.openapi import MULTIPART_SCHEMA

# The duplicate rule's defaults (service/settings.py may change them).
DUPLICATE_IOU = 0.5
DUPLICATE_CENTRE_FRACTION = 0.25


@dataclass(frozen=True)
class PredictOptions:
    """What a request asks of its answer, validated; the duplicate rule's parameters are the server's."""

    # None: the engine's default threshold (`EngineMetadata.score_threshold`).
    score_threshold: float | None = None
    max_detections: int | None = None
    classes: frozenset[int] | None = None
    # False: each detected object once, under its best class. True: every (query, class) pair of the
    # network's top-k above the threshold, as DETR evaluation uses them (one object may then appear under
    # several labels when the classifier is unsure); implies no duplicate suppression.
    all_labels: bool = False
    # Drop a detection that repeats a higher-scoring one of its class (`distinct_detections`).
    suppress_duplicates: bool = True
    duplicate_iou: float = DUPLICATE_IOU
    duplicate_centre_fraction: float = DUPLICATE_CENTRE_FRACTION


def parse_options(
    score_threshold: object,
    max_detections: object,
    classes: object,
    class_names: tuple[str, ...],
    all_labels: object = None,
    suppress_duplicates: object = None,
    defaults: PredictOptions = PredictOptions(),
) -> PredictOptions:
    """Validate the optional filters; a bad one is a 422 naming the field. What a request leaves out comes
    from `defaults` (the server's settings)."""
    given: dict[str, object] = {}
    if score_threshold is not None:
        threshold = parse_number(score_threshold, "score_threshold")
        if not 0.0 <= threshold <= 1.0:
            raise RequestError(422, "must be a number in [0, 1]", field="score_threshold")
        given["score_threshold"] = threshold
    if max_detections is not None:
        limit = parse_integer(max_detections, "max_detections")
        if limit < 1:
            raise RequestError(422, "must be a positive integer", field="max_detections")
        given["max_detections"] = limit
    if classes not in (None, "", []):
        given["classes"] = _parse_classes(classes, class_names)
    if all_labels is not None:
        given["all_labels"] = _parse_flag(all_labels, "all_labels")
    if suppress_duplicates is not None:
        given["suppress_duplicates"] = _parse_flag(suppress_duplicates, "suppress_duplicates")
    return dataclasses.replace(defaults, **given)


def _parse_flag(value: object, field: str) -> bool:
    """A boolean option from JSON (true/false) or a form field ('true' or 'false')."""
    if isinstance(value, bool):
        return value
    if value in ("true", "false"):
        return value == "true"
    raise RequestError(422, "must be true or false", field=field)


def _parse_classes(classes: object, class_names: tuple[str, ...]) -> frozenset[int]:
    if isinstance(classes, str):
        text = classes.strip()
        if text.startswith("["):
            try:
                classes = json.loads(text)
            except (ValueError, RecursionError):  # not JSON, an integer of too many digits, nesting too deep
                raise RequestError(
                    422, "must be a JSON list or comma-separated names/ids", "classes"
                ) from None
        else:
            classes = [part.strip() for part in text.split(",") if part.strip()]
    if not isinstance(classes, list):
        raise RequestError(422, "must be a list of class names or ids", field="classes")
    index = {name: i for i, name in enumerate(class_names)}
    chosen: set[int] = set()
    for item in classes:
        if isinstance(item, int) and not isinstance(item, bool) and 0 <= item < len(class_names):
            chosen.add(item)
        elif isinstance(item, str) and item in index:
            chosen.add(index[item])
        elif isinstance(item, str) and item.isascii() and item.isdigit() and _small(item) < len(class_names):
            chosen.add(_small(item))
        else:
            raise RequestError(422, f"unknown class {str(item)[:40]!r}", field="classes")
    return frozenset(chosen)


def _small(digits: str) -> int:
    """The value of an ASCII digit string, or a number larger than any class count when it is too long."""
    significant = digits.lstrip("0") or "0"
    return int(significant) if len(significant) <= 9 else 10**9


# Numbers sent as form text are spelled as JSON spells them (what the contract's `number` fields mean);
# `float()` alone would also take " 1", "1_0", "inf" or non-ASCII digits.
NUMBER_TEXT = re.compile(r"-?(0|[1-9][0-9]*)(\.[0-9]+)?([eE][+-]?[0-9]+)?")
INTEGER_TEXT = re.compile(r"-?(0|[1-9][0-9]*)")


def parse_number(value: object, field: str) -> float:
    """A finite number from JSON (int or float, not bool) or from form text in JSON's number spelling."""
    if isinstance(value, str):
        if NUMBER_TEXT.fullmatch(value) is None:
            raise RequestError(422, f"must be a number, got {value[:40]!r}", field=field)
    elif isinstance(value, bool) or not isinstance(value, int | float):
        raise RequestError(422, "must be a number", field=field)
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise RequestError(422, "must be finite (no NaN or inf)", field=field)
    return number


def parse_integer(value: object, field: str) -> int:
    """An integer as JSON Schema counts them (an int, or a number without a fractional part), or form text."""
    if isinstance(value, str) and INTEGER_TEXT.fullmatch(value):
        try:
            return int(value)
        except ValueError:  # more digits than Python converts: beyond any limit the service has
            return -sys.maxsize if value.startswith("-") else sys.maxsize
    number = parse_number(value, field)
    if not number.is_integer():
        raise RequestError(422, "must be an integer", field=field)
    return int(number)


def parse_intrinsics(
    fx: object = None, fy: object = None, cx: object = None, cy: object = None, K: object = None
) -> np.ndarray:
    """K (3, 3) from either the four pinhole parameters or a 3x3 nested list (or its JSON text)."""
    params = {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
    given = {name for name, value in params.items() if value is not None}
    if K is not None:
        if given:
            raise RequestError(422, "give either K or fx, fy, cx, cy, not both", field="K")
        return _matrix_from_K(K)
    if not given:
        raise RequestError(422, "intrinsics missing: send fx, fy, cx, cy or K (3x3)", field="fx")
    for name in params:
        if name not in given:
            raise RequestError(422, "missing (fx, fy, cx, cy are all required)", field=name)
    values = {name: parse_number(value, name) for name, value in params.items()}
    for name in ("fx", "fy"):
        if values[name] <= 0:
            raise RequestError(422, f"focal length must be > 0, got {values[name]}", field=name)
    return camera.intrinsics_from_params(values["fx"], values["fy"], values["cx"], values["cy"])


def _matrix_from_K(K: object) -> np.ndarray:
    if isinstance(K, str):
        try:
            K = json.loads(K)
        except (ValueError, RecursionError):  # not JSON, an integer of too many digits, nesting too deep
            raise RequestError(422, "must be a 3x3 JSON array", field="K") from None
    if not isinstance(K, list) or len(K) != 3 or any(not isinstance(row, list) or len(row) != 3 for row in K):
        raise RequestError(422, "must be a 3x3 array (3 rows of 3 numbers)", field="K")
    matrix = np.array(
        [[parse_number(v, f"K[{i}][{j}]") for j, v in enumerate(row)] for i, row in enumerate(K)]
    )
    if matrix[0, 0] <= 0 or matrix[1, 1] <= 0:
        raise RequestError(422, "focal lengths K[0][0] and K[1][1] must be > 0", field="K")
    if matrix[1, 0] != 0.0 or matrix[2].tolist() != [0.0, 0.0, 1.0]:
        raise RequestError(422, "must be a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]", field="K")
    return matrix


@dataclass(frozen=True)
class ParsedPredict:
    """A /predict request's validated inputs: the encoded image, K (original pixels) and the options."""

    image_bytes: bytes
    K: np.ndarray
    K_from_matrix: bool
    options: PredictOptions


async def read_body_limited(request: Request, limit: int) -> bytes:
    """The body, refusing (413) a declared or streamed length above `limit` without buffering it all."""
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            declared_bytes = int(declared)
        except ValueError:
            raise RequestError(400, "invalid Content-Length header") from None
        if declared_bytes > limit:
            raise RequestError(413, f"request body of {declared_bytes} bytes exceeds the limit of {limit}")
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise RequestError(413, f"request body exceeds the limit of {limit} bytes")
        chunks.append(chunk)
    body = b"".join(chunks)
    request._body = body  # so request.form() parses the bytes already read
    return body


def _media_type(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


async def parse_predict_request(
    request: Request, max_body_bytes: int, class_names: tuple[str, ...], defaults: PredictOptions
) -> ParsedPredict:
    """The image bytes, K and options of a /predict request; what it leaves out comes from `defaults`."""
    media_type = _media_type(request)
    if media_type not in ("multipart/form-data", "application/json"):
        raise RequestError(
            415,
            f"unsupported content type {media_type or 'none'!r}: use multipart/form-data or application/json",
        )
    body = await read_body_limited(request, max_body_bytes)
    if not body:
        raise RequestError(400, "empty request body")
    if media_type == "application/json":
        return _parse_json_body(body, class_names, defaults)
    return await _parse_multipart(request, max_body_bytes, class_names, defaults)


def _parse_json_body(body: bytes, class_names: tuple[str, ...], defaults: PredictOptions) -> ParsedPredict:
    try:
        payload = schemas.PredictJSONRequest.model_validate_json(body)
    except ValidationError as err:
        first = err.errors()[0]
        field = ".".join(str(part) for part in first["loc"]) or "body"
        raise RequestError(422, first["msg"], field=field) from None
    text = payload.image_base64.strip()
    if text.startswith("data:") and "," in text:
        text = text.split(",", 1)[1]
    try:
        image_bytes = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise RequestError(400, "not valid base64", field="image_base64") from None
    K = parse_intrinsics(payload.fx, payload.fy, payload.cx, payload.cy, payload.K)
    options = parse_options(
        payload.score_threshold,
        payload.max_detections,
        payload.classes,
        class_names,
        payload.all_labels,
        payload.suppress_duplicates,
        defaults,
    )
    return ParsedPredict(image_bytes, K, payload.K is not None, options)


async def _parse_multipart(
    request: Request, limit: int, class_names: tuple[str, ...], defaults: PredictOptions
) -> ParsedPredict:
    try:
        form = await request.form(max_files=2, max_fields=32, max_part_size=limit)
    except MultiPartException as err:
        raise RequestError(400, f"malformed multipart body: {err.message}") from None
    try:
        upload = form.get("image")
        if upload is None:
            raise RequestError(422, "missing (send the image as a file part named 'image')", field="image")
        if not isinstance(upload, UploadFile):
            raise RequestError(422, "must be a file part (with a filename), not a text field", field="image")
        image_bytes = await upload.read()

        def text(name: str) -> str | None:
            value = form.get(name)
            if isinstance(value, UploadFile):
                raise RequestError(422, "must be a text field, not a file", field=name)
            return value

        unknown = sorted(set(form.keys()) - set(MULTIPART_SCHEMA["properties"]))
        if unknown:
            raise RequestError(422, "unknown field (see the multipart schema)", field=unknown[0][:64])
        K_text = text("K")
        K = parse_intrinsics(text("fx"), text("fy"), text("cx"), text("cy"), K_text)
        options = parse_options(
            text("score_threshold"),
            text("max_detections"),
            text("classes"),
            class_names,
            text("all_labels"),
            text("suppress_duplicates"),
            defaults,
        )
    finally:
        await form.close()
    return ParsedPredict(image_bytes, K, K_text is not None, options)
