"""Test-only: a tiny ONNX graph that honours the engine contract of docs/architecture.md.

It is *not* the network: it lets the service's own tests run in a second without torch. Each of its k
detections has a fixed class, score, box in network-input pixels and depth; the translation is the box
centre back-projected with the request's network-input K, so a correct service maps `center_px` back onto
the centre of `box_xyxy` in original pixels, which the tests check. The score is shifted by the image mean
so a bright and a dark frame give different answers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

CLASS_NAMES = ("cracker_box", "sugar_box", "mug")
IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)
# What `tinypose export` writes for a checkpoint that knows its objects (one entry per class of CLASS_NAMES).
OBJECT_METADATA = {
    "obj_ids": [2, 3, 14],
    "object_box_min_m": [[-0.08, -0.11, -0.03], [-0.05, -0.09, -0.02], [-0.06, -0.05, -0.04]],
    "object_box_size_m": [[0.16, 0.22, 0.06], [0.1, 0.18, 0.04], [0.12, 0.1, 0.08]],
    "diameters_m": [0.28, 0.21, 0.17],
}


def build_contract_graph(
    path: Path,
    height: int = 192,
    width: int = 256,
    class_names: tuple[str, ...] = CLASS_NAMES,
    metadata_overrides: dict[str, str | None] | None = None,
    with_objects: bool = False,
    detections: list[tuple[int, float, tuple[float, float], tuple[float, float], float]] | None = None,
) -> Path:
    """Write the graph to `path`; `with_objects` adds OBJECT_METADATA's optional `tinypose.*` keys, then
    `metadata_overrides` edits or (value None) deletes metadata keys. `detections` replaces the four
    default ones, each as (label, logit, box centre as fractions of the input, box size in pixels, depth)."""
    detections = detections or [
        (0, 2.0, (0.5, 0.5), (60, 40), 0.8),
        (1, 1.0, (0.25, 0.3), (30, 50), 1.2),
        (2, -0.5, (0.7, 0.6), (20, 20), 0.5),
        (0, -3.0, (0.4, 0.8), (10, 16), 2.0),
    ]
    k = len(detections)
    columns = list(zip(*detections, strict=True))
    logits = np.array([columns[1]], dtype=np.float32)  # (1, k)
    labels = np.array([columns[0]], dtype=np.int64) % len(class_names)
    # Box centres (u, v) and sizes in network-input pixels, and depths in metres.
    fractions = np.array(columns[2], dtype=np.float32)
    centres = fractions * np.array([width, height], dtype=np.float32)
    sizes = np.array(columns[3], dtype=np.float32)
    boxes = np.concatenate([centres - sizes / 2, centres + sizes / 2], axis=1)[None]  # (1, k, 4)
    depths = np.array([columns[4]], dtype=np.float32)
    angle = 0.3
    rz = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    rotations = np.broadcast_to(rz.astype(np.float32), (1, k, 3, 3)).copy()

    consts = {
        "logits": logits,
        "labels_c": labels,
        "boxes_c": boxes.astype(np.float32),
        "rot_c": rotations,
        "u": centres[None, :, 0].astype(np.float32),
        "v": centres[None, :, 1].astype(np.float32),
        "z": depths,
        "axes_img": np.array([1, 2, 3], dtype=np.int64),
        "axes_last": np.array([-1], dtype=np.int64),
        "axes_1": np.array([1], dtype=np.int64),
        "flat9": np.array([-1, 9], dtype=np.int64),
        "zero": np.array(0.0, dtype=np.float32),
        "idx_fx": np.array([0], dtype=np.int64),
        "idx_cx": np.array([2], dtype=np.int64),
        "idx_fy": np.array([4], dtype=np.int64),
        "idx_cy": np.array([5], dtype=np.int64),
    }
    nodes = [
        helper.make_node("ReduceMean", ["images", "axes_img"], ["mean"], keepdims=0),  # (N,)
        helper.make_node("Unsqueeze", ["mean", "axes_1"], ["mean_n1"]),  # (N, 1)
        helper.make_node("Add", ["mean_n1", "logits"], ["shifted"]),
        helper.make_node("Sigmoid", ["shifted"], ["scores"]),
        helper.make_node("Mul", ["mean_n1", "zero"], ["zeros_n1"]),  # (N, 1) of zeros: batch broadcasting
        helper.make_node("Cast", ["zeros_n1"], ["zeros_n1_int"], to=TensorProto.INT64),
        helper.make_node("Add", ["zeros_n1_int", "labels_c"], ["labels"]),
        helper.make_node("Unsqueeze", ["zeros_n1", "axes_last"], ["zeros_n11"]),
        helper.make_node("Add", ["zeros_n11", "boxes_c"], ["boxes"]),
        helper.make_node("Unsqueeze", ["zeros_n11", "axes_last"], ["zeros_n111"]),
        helper.make_node("Add", ["zeros_n111", "rot_c"], ["rotations"]),
        helper.make_node("Reshape", ["intrinsics", "flat9"], ["k9"]),
    ]
    for name in ("fx", "cx", "fy", "cy"):
        nodes.append(helper.make_node("Gather", ["k9", f"idx_{name}"], [name], axis=1))  # (N, 1)
    nodes += [
        helper.make_node("Sub", ["u", "cx"], ["du"]),
        helper.make_node("Div", ["du", "fx"], ["xn"]),
        helper.make_node("Mul", ["xn", "z"], ["tx"]),
        helper.make_node("Sub", ["v", "cy"], ["dv"]),
        helper.make_node("Div", ["dv", "fy"], ["yn"]),
        helper.make_node("Mul", ["yn", "z"], ["ty"]),
        helper.make_node("Add", ["zeros_n1", "z"], ["tz"]),
        helper.make_node("Unsqueeze", ["tx", "axes_last"], ["tx3"]),
        helper.make_node("Unsqueeze", ["ty", "axes_last"], ["ty3"]),
        helper.make_node("Unsqueeze", ["tz", "axes_last"], ["tz3"]),
        helper.make_node("Concat", ["tx3", "ty3", "tz3"], ["translations"], axis=-1),
    ]
    graph = helper.make_graph(
        nodes,
        "tinypose_contract_test_graph",
        inputs=[
            helper.make_tensor_value_info("images", TensorProto.FLOAT, ["N", 3, height, width]),
            helper.make_tensor_value_info("intrinsics", TensorProto.FLOAT, ["N", 3, 3]),
        ],
        outputs=[
            helper.make_tensor_value_info("scores", TensorProto.FLOAT, ["N", k]),
            helper.make_tensor_value_info("labels", TensorProto.INT64, ["N", k]),
            helper.make_tensor_value_info("boxes", TensorProto.FLOAT, ["N", k, 4]),
            helper.make_tensor_value_info("rotations", TensorProto.FLOAT, ["N", k, 3, 3]),
            helper.make_tensor_value_info("translations", TensorProto.FLOAT, ["N", k, 3]),
        ],
        initializer=[numpy_helper.from_array(np.asarray(v), name) for name, v in consts.items()],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 8
    metadata = {
        "tinypose.format_version": "1",
        "tinypose.model_name": "contract-test",
        "tinypose.model_version": "0.0.1",
        "tinypose.class_names": json.dumps(list(class_names)),
        "tinypose.input_height": str(height),
        "tinypose.input_width": str(width),
        "tinypose.image_mean": json.dumps(list(IMAGE_MEAN)),
        "tinypose.image_std": json.dumps(list(IMAGE_STD)),
        "tinypose.num_select": str(k),
        "tinypose.pad_rgb": json.dumps([124, 116, 104]),
        "tinypose.config": json.dumps({"name": "contract-test"}),
    }
    if with_objects:
        metadata |= {f"tinypose.{key}": json.dumps(value) for key, value in OBJECT_METADATA.items()}
    for key, value in (metadata_overrides or {}).items():
        if value is None:
            metadata.pop(key, None)
        else:
            metadata[key] = value
    onnx.helper.set_model_props(model, metadata)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path
