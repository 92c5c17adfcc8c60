"""What the HTTP contract states beyond the type hints: the app's title and version, the hand-parsed /predict
body (one route, two content types: multipart and JSON) and the error responses of the routes.

The models of every JSON body are in `service/schemas.py`; `openapi.yaml` is generated from the app
(`tinypose openapi`) and a test keeps the committed copy equal to it.
"""

from __future__ import annotations

from service import schemas

SERVICE_VERSION = "0.1.0"
TITLE = "TinyDETR-Pose"
DESCRIPTION = (
    "6DoF object pose estimation from one RGB frame and its camera intrinsics. Poses are in the OpenCV "
    "camera frame (x right, y down, z forward), translations in metres, quaternions (x, y, z, w)."
)


def _field(kind: str, description: str, **constraints: object) -> dict:
    return {"type": kind, **constraints, "description": description}


# Form fields carry their values as text: numbers spelled as in JSON, booleans as true/false, K as JSON.
MULTIPART_SCHEMA = {
    "type": "object",
    "required": ["image"],
    "properties": {
        "image": _field("string", f"The image file: {schemas.IMAGE_RULE}", format="binary"),
        "fx": _field(
            "number",
            f"Focal length x, pixels of the original image, {schemas.FOCAL_LENGTH_RULE}.",
            exclusiveMinimum=0,
        ),
        "fy": _field(
            "number",
            f"Focal length y, pixels of the original image, {schemas.FOCAL_LENGTH_RULE}.",
            exclusiveMinimum=0,
        ),
        "cx": _field(
            "number", f"Principal point x, pixels of the original image, {schemas.PRINCIPAL_POINT_RULE}."
        ),
        "cy": _field(
            "number", f"Principal point y, pixels of the original image, {schemas.PRINCIPAL_POINT_RULE}."
        ),
        "K": {
            **schemas.pinhole_matrix_schema(),
            "description": f"Instead of fx..cy: 3x3 row-major JSON array (pixels); its principal point "
            f"{schemas.PRINCIPAL_POINT_RULE}; its focal lengths {schemas.FOCAL_LENGTH_RULE}; its skew at "
            "most fx.",
        },
        "score_threshold": _field(
            "number", f"Keep detections with score >= this; {schemas.THRESHOLD_RULE}.", minimum=0, maximum=1
        ),
        "max_detections": _field("integer", "Keep at most this many.", minimum=1),
        "classes": _field(
            "string", f"Keep only these classes, comma-separated or a JSON list: {schemas.CLASSES_RULE}."
        ),
        "all_labels": _field(
            "boolean",
            "true: list an object under every class above the threshold, not once under its best "
            "(and suppress no duplicates).",
        ),
        "suppress_duplicates": _field("boolean", schemas.SUPPRESS_DUPLICATES_RULE),
    },
    "additionalProperties": False,
    # The intrinsics: fx, fy, cx and cy, or K, never both (`false`: the field must be absent).
    "anyOf": [
        {"title": "fx, fy, cx and cy", "required": list(schemas.PINHOLE_FIELDS), "properties": {"K": False}},
        {"title": "K", "required": ["K"], "properties": dict.fromkeys(schemas.PINHOLE_FIELDS, False)},
    ],
}
PREDICT_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": MULTIPART_SCHEMA,
                "encoding": {"image": {"contentType": ", ".join(schemas.IMAGE_MEDIA_TYPES)}},
            },
            "application/json": {"schema": schemas.PredictJSONRequest.model_json_schema()},
        },
    }
}


def error_responses(*codes: int) -> dict[int | str, dict]:
    """The JSON error body (ErrorResponse) under each status code."""
    return {code: {"model": schemas.ErrorResponse} for code in codes}


PREDICT_ERRORS = error_responses(400, 413, 415, 422, 503)
JPEG_RESPONSE = {200: {"content": {"image/jpeg": {"schema": {"type": "string", "format": "binary"}}}}}
# KServe v2 health: the answer is the status code alone.
PROBE_RESPONSES = {200: {"description": "True"}, 400: {"description": "False"}}
