"""ONNX export of the whole model, decoding included, for onnxruntime (the service) and TensorRT (Jetson).

Graph contract (docs/architecture.md)
-------------------------------------
* inputs: `images` float32 (N, 3, H, W), RGB in [0, 1] normalised with the metadata's mean/std, letterboxed
  with `model.camera.letterbox`; `intrinsics` float32 (N, 3, 3), K of the letterboxed input in pixels.
* outputs (k = num_select): `scores` (N, k) sigmoid scores, `labels` (N, k) int64 class index,
  `boxes` (N, k, 4) xyxy in network-input pixels, `rotations` (N, k, 3, 3) camera-frame R (model -> camera),
  `translations` (N, k, 3) metres, OpenCV camera frame (x right, y down, z forward).
* N is dynamic; H and W are fixed at export (they are in the metadata). Opset 17, TorchScript exporter.
* The rotation head's 6 numbers are the first two *columns* of R, (r11, r21, r31, r12, r22, r32); Gram-Schmidt
  makes them orthonormal and the third column is their cross product. With the default allocentric head the
  graph then applies R = R_ray(t) @ R_allo, R_ray the smallest rotation taking the optical axis onto t.
* t = t_z K^-1 (u, v, 1), with (u, v) the predicted projected centre in input pixels and
  t_z = exp(log_depth) * sqrt(fx fy) / canonical_focal (canonical_focal in `tinypose.config`); with
  `pose.depth_from_box` the graph forms log_depth from the head's log size and the predicted box.

Two targets (`export_onnx(target=...)`, `tinypose export --target`), the same answers (within 1e-4, tests):
* `onnxruntime` (the default, what `tinypose serve` runs on CPU): each encoder attention core is one
  `com.microsoft.MultiHeadAttention` (`model.fused_attention`), onnxruntime's flash-attention kernel.
  TensorRT cannot parse that op. Metadata `tinypose.attention` = "fused".
* `tensorrt` (Jetson, trtexec): the standard graph, `tinypose.attention` = "standard". It uses only ops that
  TensorRT 8.5 parses (checked at export by `unsupported_ops`): LayerNorm is written out as
  ReduceMean/Sub/Pow/Sqrt/Div (ONNX LayerNormalization needs TensorRT >= 8.6; onnxruntime re-fuses the
  pattern), the ViT position embedding is precomputed for the export size (no bicubic Resize), and
  deformable attention is GridSample (TensorRT >= 8.5). Spatial shapes are constants.

Jetson fp16 engine (JetPack 5.1 ships TensorRT 8.5.2), from `tinypose export --target tensorrt`::

    tinypose export --weights CKPT --target tensorrt --height 640 --width 640 --output tinydetr_pose.onnx
    /usr/src/tensorrt/bin/trtexec --onnx=tinydetr_pose.onnx --saveEngine=tinydetr_pose_fp16.engine \\
        --fp16 --memPoolSize=workspace:2048 \\
        --minShapes=images:1x3x640x640,intrinsics:1x3x3 \\
        --optShapes=images:1x3x640x640,intrinsics:1x3x3 \\
        --maxShapes=images:4x3x640x640,intrinsics:4x3x3

(use the H x W in `tinypose.input_height/width`; TensorRT returns `labels` as int32; check the fp16
engine's translations against the fp32 engine on a few frames, depth goes through exp()).
"""

from __future__ import annotations

import copy
import json
import os
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from model.camera import LETTERBOX_PAD_RGB
from model.config import ModelConfig
from model.onnx_contract import (
    ATTENTION_FUSED,
    ATTENTION_KEY,
    ATTENTION_STANDARD,
    FORMAT_VERSION,
    INPUT_NAMES,
    OBJECT_METADATA_KEYS,
    OUTPUT_NAMES,
    PRECISION_FLOAT32,
    PRECISION_KEY,
    SCORE_THRESHOLD_KEY,
    metadata_key,
    require_tinypose_engine,
)
from model.postprocess import DetectionModel
from model.projector import ChannelsFirstLayerNorm

OPSET = 17

# Export targets: the graph is written for the runtime that will load it (module docstring).
TARGET_ONNXRUNTIME = "onnxruntime"
TARGET_TENSORRT = "tensorrt"
TARGETS: tuple[str, ...] = (TARGET_ONNXRUNTIME, TARGET_TENSORRT)
DEFAULT_TARGET = TARGET_ONNXRUNTIME
# `tinypose.attention` per target: what the graph's encoder attention is.
ATTENTION_BY_TARGET = {TARGET_ONNXRUNTIME: ATTENTION_FUSED, TARGET_TENSORRT: ATTENTION_STANDARD}

# Ops the ONNX parser of TensorRT 8.5 imports (onnx-tensorrt 8.5 operators.md), restricted to those a
# DETR-like graph can plausibly contain.
TENSORRT_85_OPS = frozenset(
    {
        "Abs",
        "Add",
        "And",
        "ArgMax",
        "ArgMin",
        "BatchNormalization",
        "Cast",
        "Ceil",
        "Clip",
        "Concat",
        "Constant",
        "ConstantOfShape",
        "Conv",
        "ConvTranspose",
        "Cos",
        "CumSum",
        "Div",
        "Einsum",
        "Equal",
        "Erf",
        "Exp",
        "Expand",
        "Flatten",
        "Floor",
        "Gather",
        "GatherElements",
        "GatherND",
        "Gemm",
        "GlobalAveragePool",
        "Greater",
        "GreaterOrEqual",
        "GridSample",
        "HardSigmoid",
        "Identity",
        "InstanceNormalization",
        "LeakyRelu",
        "Less",
        "LessOrEqual",
        "Log",
        "LogSoftmax",
        "MatMul",
        "Max",
        "MaxPool",
        "Mean",
        "Min",
        "Mod",
        "Mul",
        "Neg",
        "NonZero",
        "Not",
        "Or",
        "Pad",
        "Pow",
        "Range",
        "Reciprocal",
        "ReduceL2",
        "ReduceMax",
        "ReduceMean",
        "ReduceMin",
        "ReduceProd",
        "ReduceSum",
        "Relu",
        "Reshape",
        "Resize",
        "ScatterElements",
        "ScatterND",
        "Shape",
        "Sigmoid",
        "Sign",
        "Sin",
        "Slice",
        "Softmax",
        "Softplus",
        "Split",
        "Sqrt",
        "Squeeze",
        "Sub",
        "Sum",
        "Tanh",
        "Tile",
        "TopK",
        "Transpose",
        "Trilu",
        "Unsqueeze",
        "Where",
        "Xor",
    }
)


class DecomposedLayerNorm(nn.Module):
    """LayerNorm over the last axis from elementwise ops, for TensorRT < 8.6."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor, eps: float, channels_first: bool) -> None:
        super().__init__()
        self.weight = nn.Parameter(weight.detach().clone())
        self.bias = nn.Parameter(bias.detach().clone())
        self.eps = eps
        self.channels_first = channels_first

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        axis = 1 if self.channels_first else -1
        mean = x.mean(axis, keepdim=True)
        centred = x - mean
        # Pow(2), not Mul: the exact pattern onnxruntime's LayerNormFusion recognises.
        normed = centred / torch.sqrt(centred.pow(2).mean(axis, keepdim=True) + self.eps)
        if self.channels_first:
            return normed * self.weight[:, None, None] + self.bias[:, None, None]
        return normed * self.weight + self.bias


def decompose_layer_norms(module: nn.Module) -> int:
    """Replace every LayerNorm in `module` (in place) by `DecomposedLayerNorm`; returns how many."""
    count = 0
    for name, child in list(module.named_children()):
        if isinstance(child, nn.LayerNorm):
            replacement = DecomposedLayerNorm(child.weight, child.bias, child.eps, channels_first=False)
        elif isinstance(child, ChannelsFirstLayerNorm):
            replacement = DecomposedLayerNorm(child.weight, child.bias, child.eps, channels_first=True)
        else:
            count += decompose_layer_norms(child)
            continue
        setattr(module, name, replacement)
        count += 1
    return count


def prepare_for_export(
    model: nn.Module, input_hw: tuple[int, int], num_select: int, native_layer_norm: bool = False
) -> DetectionModel:
    """A copy of the network, in eval mode, with decoding attached and export-friendly modules."""
    network = copy.deepcopy(model).float().eval()
    patch = network.config.encoder.patch_size
    network.backbone[0].encoder.freeze_position_embedding(input_hw[0] // patch, input_hw[1] // patch)
    if not native_layer_norm:
        decompose_layer_norms(network)
    return DetectionModel(network, num_select).eval()


def export_metadata(
    config: ModelConfig, model_version: str, objects: dict | None = None, score_threshold: float | None = None
) -> dict[str, str]:
    """The `tinypose.*` metadata_props: everything the torch-free service needs besides the graph.

    `objects` is the checkpoint's metadata; its `OBJECT_METADATA_KEYS` entries are written as JSON. The keys
    and their reader are `model.onnx_contract`'s.
    """
    extra = {
        metadata_key(key): json.dumps(objects[key])
        for key in OBJECT_METADATA_KEYS
        if objects and key in objects
    }
    if score_threshold is not None:
        extra[SCORE_THRESHOLD_KEY] = score_threshold_text(score_threshold)
    fields = {
        "format_version": FORMAT_VERSION,
        "model_name": f"tinydetr-pose-{config.name}",
        "model_version": model_version,
        "class_names": json.dumps(list(config.class_names)),
        "input_height": str(config.input_height),
        "input_width": str(config.input_width),
        "image_mean": json.dumps(list(config.image_mean)),
        "image_std": json.dumps(list(config.image_std)),
        "num_select": str(config.num_select),
        "pad_rgb": json.dumps(list(LETTERBOX_PAD_RGB)),
        "config": config.to_json(),
    }
    return extra | {metadata_key(name): value for name, value in fields.items()}


def export_onnx(
    model: nn.Module,
    output: str | os.PathLike,
    input_hw: tuple[int, int] | None = None,
    model_version: str = "untrained",
    native_layer_norm: bool = False,
    opset: int = OPSET,
    objects: dict | None = None,
    fp16_weights: bool = False,
    score_threshold: float | None = None,
    fused_attention: bool | None = None,
    target: str | None = None,
) -> Path:
    """Export `model` (a TinyDETRPose) with decoding to one ONNX file and write the metadata.

    The export size defaults to the config's; a different size is written into the metadata's config too.
    `score_threshold` becomes the engine's default threshold (`tinypose.score_threshold`).
    `target` picks the runtime the graph is for (module docstring): "onnxruntime" (the default, encoder
    attention fused) or "tensorrt" (the standard graph; an op TensorRT 8.5 cannot parse fails the export,
    LayerNormalization excepted with `native_layer_norm`). `fused_attention` is the deprecated spelling:
    True is target "onnxruntime", False "tensorrt". `tinypose.attention` says which graph was written.
    """
    import onnx

    target = resolve_target(target, fused_attention)
    config: ModelConfig = model.config
    if input_hw is not None and tuple(input_hw) != (config.input_height, config.input_width):
        config = config.replace(input_height=int(input_hw[0]), input_width=int(input_hw[1]))
    height, width = config.input_height, config.input_width
    wrapped = prepare_for_export(model, (height, width), config.num_select, native_layer_norm)
    custom_opsets = None
    if target == TARGET_ONNXRUNTIME:
        from model.fused_attention import ORT_DOMAIN, ORT_DOMAIN_VERSION, fuse_encoder_attention

        fuse_encoder_attention(wrapped)
        custom_opsets = {ORT_DOMAIN: ORT_DOMAIN_VERSION}
    images = torch.zeros(1, 3, height, width)
    intrinsics = default_intrinsics(height, width)[None]
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    batch_axis = {0: "batch"}
    tmp = output.with_name(output.name + ".tmp")
    # Shapes are fixed per export on purpose; the tracer's warnings about Python ints are expected.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            wrapped,
            (images, intrinsics),
            str(tmp),
            input_names=list(INPUT_NAMES),
            output_names=list(OUTPUT_NAMES),
            dynamic_axes={name: batch_axis for name in (*INPUT_NAMES, *OUTPUT_NAMES)},
            opset_version=opset,
            do_constant_folding=True,
            dynamo=False,
            custom_opsets=custom_opsets,
        )
    proto = onnx.load(str(tmp))
    if target == TARGET_TENSORRT:
        missing = unsupported_ops(proto) - ({"LayerNormalization"} if native_layer_norm else set())
        if missing:
            tmp.unlink(missing_ok=True)
            from model.errors import ConfigError

            raise ConfigError(f"target tensorrt: the graph holds ops TensorRT 8.5 cannot parse: "
                              f"{', '.join(sorted(missing))}")  # fmt: skip
    metadata = export_metadata(config, model_version, objects, score_threshold)
    metadata[ATTENTION_KEY] = ATTENTION_BY_TARGET[target]
    metadata[PRECISION_KEY] = PRECISION_FLOAT32
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    if fp16_weights:
        store_weights_as_float16(proto)
    proto.producer_name = "tinydetr-pose"
    onnx.save(proto, str(tmp))
    os.replace(tmp, output)
    return output


def resolve_target(target: str | None, fused_attention: bool | None = None) -> str:
    """The export target from `target` or the deprecated `fused_attention` flag; a conflict is an error.

    Kept so that callers written for the boolean still get the graph they asked for.
    """
    from model.errors import ConfigError

    if target is not None and target not in TARGETS:
        raise ConfigError(f"export target {target!r}: choose {' or '.join(TARGETS)}")
    if fused_attention is None:
        return target or DEFAULT_TARGET
    warnings.warn(
        "fused_attention is deprecated: pass target='onnxruntime' (fused, the default) or 'tensorrt'",
        DeprecationWarning,
        stacklevel=3,
    )
    implied = TARGET_ONNXRUNTIME if fused_attention else TARGET_TENSORRT
    if target is not None and target != implied:
        raise ConfigError(f"fused_attention={fused_attention} contradicts target {target!r}")
    return implied


def score_threshold_text(value: float) -> str:
    """The metadata text of a default score threshold; outside [0, 1] is a ConfigError."""
    from model.errors import ConfigError

    if not 0.0 <= float(value) <= 1.0:
        raise ConfigError(f"score threshold {value!r}: must be a number in [0, 1]")
    return repr(float(value))


def set_score_threshold(path: str | os.PathLike, score_threshold: float) -> Path:
    """Set the default score threshold of an exported engine in place.

    Only the metadata_props change: the graph and its weights are written back byte for byte (external data
    files are left alone). A file that is not a TinyDETR-Pose engine is a CheckpointError.
    """
    import onnx

    from model.errors import CheckpointError

    path = Path(path)
    text = score_threshold_text(score_threshold)
    try:
        proto = onnx.load(str(path), load_external_data=False)
    except Exception as err:  # onnx raises protobuf's DecodeError, OSError, ... for a bad file
        reason = str(err).strip()[:200] or type(err).__name__
        raise CheckpointError(path, f"cannot read ONNX model: {reason}") from None
    entries = {entry.key: entry for entry in proto.metadata_props}
    require_tinypose_engine(entries, path)
    entry = entries.get(SCORE_THRESHOLD_KEY) or proto.metadata_props.add(key=SCORE_THRESHOLD_KEY)
    entry.value = text
    tmp = path.with_name(path.name + ".tmp")
    onnx.save(proto, str(tmp))
    os.replace(tmp, path)
    return path


def store_weights_as_float16(proto: Any, min_elements: int = 1024) -> int:
    """Store large float32 initializers as float16, each followed by a Cast back to float32.

    Computation stays float32 (onnxruntime and TensorRT fold the casts at load time), only the file halves.
    Returns the number of converted tensors.
    """
    import numpy as np
    from onnx import TensorProto, helper, numpy_helper

    graph = proto.graph
    casts, kept, converted = [], [], 0
    for init in graph.initializer:
        if init.data_type != TensorProto.FLOAT or int(np.prod(init.dims)) < min_elements:
            kept.append(init)
            continue
        half = numpy_helper.from_array(numpy_helper.to_array(init).astype(np.float16), f"{init.name}__fp16")
        kept.append(half)
        casts.append(helper.make_node("Cast", [half.name], [init.name], to=TensorProto.FLOAT))
        converted += 1
    del graph.initializer[:]
    graph.initializer.extend(kept)
    nodes = casts + list(graph.node)
    del graph.node[:]
    graph.node.extend(nodes)
    return converted


def default_intrinsics(height: int, width: int, focal: float | None = None) -> torch.Tensor:
    """A plausible K for an input size (focal = max side, principal point at the centre); for tracing."""
    f = float(focal if focal is not None else max(height, width))
    return torch.tensor([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def graph_ops(path_or_proto: Any) -> set[str]:
    """The op types in an ONNX model's main graph."""
    import onnx

    proto = path_or_proto if isinstance(path_or_proto, onnx.ModelProto) else onnx.load(str(path_or_proto))
    return {node.op_type for node in proto.graph.node}


def unsupported_ops(path_or_proto: Any) -> set[str]:
    """Ops in the graph that TensorRT 8.5's ONNX parser lacks (empty when the graph is deployable)."""
    return graph_ops(path_or_proto) - TENSORRT_85_OPS
