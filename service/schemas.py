"""Pydantic models of every JSON body the service sends or accepts; their descriptions are the API's units.

Frames and units: poses are in the OpenCV camera frame (x right, y down, z forward), translations and
depths in metres, pixels in the original image with BOP's continuous convention (pixel (i, j) covers
[i, i+1) x [j, j+1)). Quaternions are (x, y, z, w), scalar last.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from service.preprocessing import FOCAL_MAX_FRACTION, FOCAL_MIN_FRACTION

CAMERA_FRAME = "opencv_camera"


class Detection(BaseModel):
    class_id: int = Field(description="Class index into the model's class list (0-based).")
    label: str = Field(description="Class name.")
    obj_id: int | None = Field(
        None, description="BOP object id of the class, when the engine knows it (null otherwise)."
    )
    score: float = Field(description="Detection confidence in [0, 1] (sigmoid of the class logit).")
    box_xyxy: list[float] = Field(
        min_length=4,
        max_length=4,
        description="Axis-aligned box (x_min, y_min, x_max, y_max) in pixels of the original image.",
    )
    rotation: list[list[float]] = Field(
        description="Rotation matrix R (3x3, row-major: a list of 3 rows) mapping object-model coordinates "
        "to the OpenCV camera frame (x right, y down, z forward), BOP's cam_R_m2c.",
    )
    quaternion_xyzw: list[float] = Field(
        min_length=4,
        max_length=4,
        description="The same rotation as a unit quaternion in (x, y, z, w) order, scalar last, w >= 0.",
    )
    translation_m: list[float] = Field(
        min_length=3,
        max_length=3,
        description="Translation t of the object-model origin in the OpenCV camera frame, in metres.",
    )
    center_px: list[float] = Field(
        min_length=2,
        max_length=2,
        description="The object origin projected into the original image with the request's K, "
        "(u, v) in pixels.",
    )
    depth_m: float = Field(description="Depth of the object origin along the optical axis (t_z), in metres.")


class Timings(BaseModel):
    decode_ms: float = Field(description="Image decoding, milliseconds.")
    preprocess_ms: float = Field(description="Letterbox and normalisation, milliseconds.")
    queue_ms: float = Field(description="Waiting for the engine (queue and micro-batch), milliseconds.")
    inference_ms: float = Field(description="The engine call, milliseconds.")
    postprocess_ms: float = Field(description="Thresholding and mapping back to the image, milliseconds.")
    total_ms: float = Field(description="Whole request inside the server, milliseconds.")


class ImageSize(BaseModel):
    width: int = Field(description="Original image width in pixels.")
    height: int = Field(description="Original image height in pixels.")


class PredictResponse(BaseModel):
    request_id: str = Field(description="Identifier of this request (echoes X-Request-ID when given).")
    model_name: str
    model_version: str
    camera_frame: str = Field(
        CAMERA_FRAME, description="Frame of all poses: OpenCV camera (x right, y down, z forward)."
    )
    image: ImageSize
    timings: Timings
    detections: list[Detection] = Field(description="Objects above the score threshold, best first.")


PINHOLE_FIELDS = ("fx", "fy", "cx", "cy")
# What an uploaded image may be; the server reads the format from the file's first bytes.
IMAGE_MEDIA_TYPES = ("image/jpeg", "image/png", "image/bmp", "image/webp")
# The rules no JSON Schema can state, since they depend on the image or on the loaded model.
IMAGE_RULE = "JPEG, PNG, BMP or WebP; one that does not decode is a 400."
PRINCIPAL_POINT_RULE = "at most one image size outside the image (a 422 otherwise)"
FOCAL_LENGTH_RULE = (
    f"{FOCAL_MIN_FRACTION:g} to {FOCAL_MAX_FRACTION:g} times the image's width (fx) or height (fy), "
    "a 422 otherwise"
)
CLASSES_RULE = "names or ids of the model's classes (GET /v1/model); any other is a 422"
THRESHOLD_RULE = "default: the engine's score_threshold (GET /v1/model)"
SUPPRESS_DUPLICATES_RULE = (
    "true: drop a detection when a higher-scoring one of the same class overlaps its box (IoU above 0.5) "
    "or has its 3D centre within a quarter of the object's diameter; false: keep them; default: the "
    "server's setting (GET /v1/model). all_labels=true suppresses nothing."
)


def pinhole_matrix_schema() -> dict:
    """JSON Schema of K: 3 rows of 3 numbers, [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0."""
    number, positive = {"type": "number"}, {"type": "number", "exclusiveMinimum": 0}

    def row(*cells: dict) -> dict:
        return {"type": "array", "prefixItems": list(cells), "minItems": 3, "maxItems": 3}

    return row(
        row(positive, number, number),
        row({"const": 0}, positive, number),
        row({"const": 0}, {"const": 0}, {"const": 1}),
    )


def _intrinsics_required(schema: dict) -> None:
    """The JSON body names its intrinsics as fx, fy, cx and cy, or as K, never both (null is absent)."""
    schema["anyOf"] = [
        {
            "title": "fx, fy, cx and cy",
            "required": list(PINHOLE_FIELDS),
            "properties": {**{name: {"type": "number"} for name in PINHOLE_FIELDS}, "K": {"type": "null"}},
        },
        {
            "title": "K",
            "required": ["K"],
            "properties": {"K": {"type": "array"}, **{name: {"type": "null"} for name in PINHOLE_FIELDS}},
        },
    ]


class PredictJSONRequest(BaseModel):
    """The application/json form of /predict, for clients that cannot send multipart."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_intrinsics_required)

    image_base64: str = Field(
        description=f"The encoded image in base64, optionally as a data: URL. {IMAGE_RULE}",
        json_schema_extra={"format": "byte"},
    )
    fx: float | None = Field(
        None, gt=0, description=f"Focal length x in pixels of the original image, {FOCAL_LENGTH_RULE}."
    )
    fy: float | None = Field(
        None, gt=0, description=f"Focal length y in pixels of the original image, {FOCAL_LENGTH_RULE}."
    )
    cx: float | None = Field(
        None, description=f"Principal point x in pixels of the original image, {PRINCIPAL_POINT_RULE}."
    )
    cy: float | None = Field(
        None, description=f"Principal point y in pixels of the original image, {PRINCIPAL_POINT_RULE}."
    )
    K: list[list[float]] | None = Field(
        None,
        description=f"Instead of fx..cy: the intrinsics as a 3x3 row-major array (pixels); its principal "
        f"point {PRINCIPAL_POINT_RULE}; its focal lengths {FOCAL_LENGTH_RULE}; its skew at most fx.",
        json_schema_extra={"anyOf": [pinhole_matrix_schema(), {"type": "null"}]},
    )
    score_threshold: float | None = Field(
        None, ge=0, le=1, description=f"Keep detections with score >= this (0..1); {THRESHOLD_RULE}."
    )
    max_detections: int | None = Field(None, ge=1, description="Keep at most this many detections.")
    classes: list[str | int] | None = Field(None, description=f"Keep only these classes: {CLASSES_RULE}.")
    all_labels: bool | None = Field(
        None,
        description="List an object under every class scoring above the threshold (DETR's top-k over "
        "query x class pairs) instead of once, under its best class (the default); suppresses no duplicates.",
    )
    suppress_duplicates: bool | None = Field(None, description=SUPPRESS_DUPLICATES_RULE)

    @field_validator("max_detections", mode="before")
    @classmethod
    def _integral_number(cls, value: object) -> object:
        """JSON Schema counts 8.0 as an integer; strict validation alone would refuse it."""
        return int(value) if isinstance(value, float) and value.is_integer() else value


class ErrorResponse(BaseModel):
    error: str = Field(description="What was wrong, in one line.")
    field: str | None = Field(None, description="The request field at fault, when there is one.")
    request_id: str | None = None


class ProbeResponse(BaseModel):
    status: str = Field(description="'ok' when alive/ready, else the reason.")


class ModelObject(BaseModel):
    """What the engine knows about one class's object; the object fields are null when it was exported
    without object metadata."""

    class_id: int = Field(description="Class index (0-based).")
    label: str = Field(description="Class name.")
    obj_id: int | None = Field(None, description="BOP object id of the class, when known.")
    box_min_m: list[float] | None = Field(
        None,
        min_length=3,
        max_length=3,
        description="Min corner (x, y, z) of the object's axis-aligned box in its model frame, metres.",
    )
    box_size_m: list[float] | None = Field(
        None,
        min_length=3,
        max_length=3,
        description="Edge lengths (x, y, z) of the object's axis-aligned box in its model frame, metres.",
    )
    diameter_m: float | None = Field(None, description="Object diameter (largest point distance), metres.")


class ModelInfo(BaseModel):
    model_name: str
    model_version: str
    format_version: str
    class_names: list[str]
    input_height: int = Field(description="Network input height in pixels.")
    input_width: int = Field(description="Network input width in pixels.")
    num_select: int = Field(description="Detections the engine returns per image before thresholding.")
    score_threshold: float = Field(
        description="The engine's default score threshold: what a request without score_threshold gets."
    )
    suppress_duplicates: bool = Field(
        description="Whether a request without suppress_duplicates has its duplicates suppressed."
    )
    objects: list[ModelObject] = Field(
        description="One entry per class, in class-index order: BOP object id and model box when known."
    )
    providers: list[str] = Field(description="onnxruntime execution providers in use, in priority order.")
    onnxruntime_version: str
    service_version: str
    engine_mode: Literal["batch", "parallel"] = Field(
        description="How engine calls share the cores, as chosen at start-up: micro-batches, or one "
        "single-threaded call per request, several at once."
    )
    batch_max_size: int = Field(description="Requests one engine call may take (1 in parallel mode).")
    max_concurrency: int = Field(description="Engine calls that may run at once.")


# KServe v2 / Open Inference Protocol metadata


class TensorMetadata(BaseModel):
    name: str
    datatype: str
    shape: list[int] = Field(description="Dimensions; -1 marks a variable one.")


class ServerMetadata(BaseModel):
    name: str
    version: str
    extensions: list[str]


class ModelObjectParameters(BaseModel):
    """A TinyDETR-Pose extension of the KServe model metadata; the object fields are omitted when the
    engine does not know its objects."""

    class_names: list[str] = Field(description="Class names in class-index order.")
    score_threshold: float = Field(description="The engine's default score threshold.")
    obj_ids: list[int] | None = Field(None, description="BOP object id per class index.")
    object_box_size_m: list[list[float]] | None = Field(
        None, description="Per class: edge lengths (x, y, z) of the object's box in its model frame, metres."
    )
    object_box_min_m: list[list[float]] | None = Field(
        None, description="Per class: min corner (x, y, z) of the object's box in its model frame, metres."
    )


class ModelMetadata(BaseModel):
    name: str
    versions: list[str]
    platform: str
    inputs: list[TensorMetadata]
    outputs: list[TensorMetadata]
    parameters: ModelObjectParameters | None = Field(
        None, description="Class names, the default score threshold, and object ids and box sizes per class."
    )
