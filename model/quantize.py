"""Static INT8 quantisation of an exported engine (QDQ, onnxruntime.quantization), calibrated on real frames.

Only the layers where the network spends its time become INT8: the linear layers (MatMul / Gemm with a
constant weight) and convolutions of the parts named in `QuantizeConfig.parts`, with per-channel int8 weights
and int8 activations whose ranges come from calibration frames. Everything whose accuracy the pose needs
stays float32: the attention cores and their softmax (the fused MultiHeadAttention or MatMul/Softmax), the
deformable attention's sampling offsets, weights and GridSample, the class, box and pose heads, and the
in-graph decoding (top-k, Gram-Schmidt, K^-1, exp of the depth).

`graph_part(node_name)` maps an ONNX node to the part of the network it belongs to (by the module path the
exporter writes into node names); the quantiser selects by it and `benchmarks/latency.py` sums onnxruntime's
profile by it.

The calibration frames arrive as ready network inputs (`images`, `intrinsics` feeds): this module knows no
datasets (`training/export_command.py` reads a BOP split with the one letterbox and normaliser).
"""

from __future__ import annotations

import itertools
import logging
import os
import re
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from model.errors import ConfigError
from model.onnx_contract import PRECISION_INT8, PRECISION_KEY, require_tinypose_engine

PARTS: tuple[str, ...] = (
    "encoder attention",
    "encoder MLP",
    "encoder other",
    "projector",
    "decoder",
    "heads",
    "decoding",
)
# Parts whose linear layers and convolutions become INT8 by default: 97 % of the FLOPs at 640 x 640. The
# decoder (100 queries) costs little and its deformable sampling is position-critical; the heads regress the
# pose directly.
DEFAULT_PARTS: tuple[str, ...] = ("encoder attention", "encoder MLP", "encoder other", "projector")
QUANTIZED_OPS: tuple[str, ...] = ("MatMul", "Gemm", "Conv")
# Inside the decoder these linear layers place and weight the deformable-attention samples: always float.
FLOAT_ONLY = re.compile(r"/cross_attn/(sampling_offsets|attention_weights)/")

_PART_PATTERNS: tuple[tuple[re.Pattern[str], str], ...] = (
    (re.compile(r"/encoder/blocks\.\d+/attn/"), "encoder attention"),
    (re.compile(r"/encoder/blocks\.\d+/mlp/"), "encoder MLP"),
    (re.compile(r"/backbone\.0/encoder/"), "encoder other"),
    (re.compile(r"/backbone\.0/projector/"), "projector"),
    (re.compile(r"/network/transformer/"), "decoder"),
    (re.compile(r"/network/(pose_heads|bbox_embed|class_embed)/"), "heads"),
)


def graph_part(node_name: str, *tensor_names: str) -> str:
    """The part of the network an exported node belongs to, from its name or else its tensors' names.

    Nodes that onnxruntime creates get names without the module path (`BiasGelu_token_3`); their tensors
    keep it, so pass those too (outputs first); they count only for such nodes. Nodes outside every module
    are the in-graph decoding.
    """
    names = (node_name,) if node_name.startswith("/") else (node_name, *tensor_names)
    for name in names:
        for pattern, part in _PART_PATTERNS:
            if pattern.search(name):
                return part
    return "decoding"


@dataclass(frozen=True)
class QuantizeConfig:
    """How the engine is quantised.

    `activation_type` uint8 (U8S8, the default) or int8 (S8S8); weights are symmetric int8, per output
    channel unless `per_channel` is off. On x86 onnxruntime fuses DQ-Conv-Q into QLinearConv only for uint8
    activations: with int8 ones every convolution stays float and dequantises its weights on each run.
    `activation_symmetric` puts the activations' zero point at the middle of the range.
    `calibration_method` is onnxruntime's: minmax, entropy or percentile (`percentile` of the histogram
    kept). quantize_static gives entropy 128 histogram bins for 128 quantised ones, so its threshold search
    has one candidate, the full range: the same scales as minmax. `reduce_range` (the default) stores 7-bit
    weights: without VNNI, AVX2's u8 x s8 multiply-add saturates its int16 sums on full-range weights,
    which cost the bundled model 1.7 AUC points (0.5 with it). `float_layers` are regular expressions over
    node names that stay float32 although their part is quantised.
    """

    parts: tuple[str, ...] = DEFAULT_PARTS
    activation_type: str = "uint8"
    activation_symmetric: bool = False
    per_channel: bool = True
    calibration_method: str = "minmax"
    percentile: float = 99.999
    reduce_range: bool = True
    float_layers: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = sorted(set(self.parts) - set(PARTS))
        if unknown or not self.parts:
            raise ConfigError(f"quantised parts {unknown or '[]'}: choose among {', '.join(PARTS)}")
        if self.activation_type not in ("int8", "uint8"):
            raise ConfigError(f"activation type {self.activation_type!r}: expected int8 or uint8")
        if self.calibration_method not in ("minmax", "entropy", "percentile"):
            raise ConfigError(f"calibration method {self.calibration_method!r}: expected minmax, entropy or "
                              "percentile")  # fmt: skip
        if not 50.0 < self.percentile <= 100.0:
            raise ConfigError(f"calibration percentile {self.percentile}: expected a value in (50, 100]")
        for pattern in self.float_layers:
            try:
                re.compile(pattern)
            except re.error as error:
                raise ConfigError(f"float layer pattern {pattern!r}: {error}") from None


def nodes_to_quantize(proto: Any, parts: Iterable[str], float_layers: Iterable[str] = ()) -> list[str]:
    """Names of the MatMul / Gemm / Conv nodes of `parts` whose weight is a constant (never an attention
    core's q k^T or its product with v), minus the deformable sampling's linear layers and the nodes that
    a `float_layers` pattern matches."""
    wanted = set(parts)
    kept_float = [re.compile(pattern) for pattern in float_layers]
    constants = {init.name for init in proto.graph.initializer}
    constants |= {out for node in proto.graph.node if node.op_type == "Constant" for out in node.output}
    chosen = []
    for node in proto.graph.node:
        if node.op_type not in QUANTIZED_OPS or graph_part(node.name) not in wanted:
            continue
        if FLOAT_ONLY.search(node.name) or len(node.input) < 2 or node.input[1] not in constants:
            continue
        if any(pattern.search(node.name) for pattern in kept_float):
            continue
        chosen.append(node.name)
    return chosen


def own_conv_biases(proto: Any) -> int:
    """Give every Conv its own bias initializer (in place); returns how many were copied.

    The exporter stores equal constants once (the zero biases of an untrained network) and hands them to
    the other users through Identity nodes, but the quantiser writes a Conv's bias as int32 with that
    Conv's own scale only from an initializer of its own; a shared bias stays float and keeps onnxruntime
    from fusing the Conv into QLinearConv.
    """
    from onnx import numpy_helper

    initializers = {init.name: init for init in proto.graph.initializer}
    aliases = {n.output[0]: n.input[0] for n in proto.graph.node if n.op_type == "Identity"}
    seen: set[str] = set()
    copied = 0
    for node in proto.graph.node:
        if node.op_type != "Conv" or len(node.input) < 3:
            continue
        source = aliases.get(node.input[2], node.input[2])
        if source not in initializers:
            continue
        if source in seen or source != node.input[2]:
            twin = numpy_helper.from_array(numpy_helper.to_array(initializers[source]), f"{node.name}/bias")
            proto.graph.initializer.append(twin)
            node.input[2] = twin.name
            copied += 1
        seen.add(source)
    return copied


def with_tensor_types(proto: Any) -> Any:
    """`proto` with a type on every tensor, across onnxruntime's own ops too.

    The quantiser puts Q/DQ only on tensors whose type it knows. ONNX shape inference stops at an op of
    another domain (the fused MultiHeadAttention), leaving everything after the first encoder block
    untyped; its output has the type and shape of its query input, so that is declared and inference rerun
    until every such output is known.
    """
    import onnx

    typed = onnx.shape_inference.infer_shapes(proto)
    for _ in range(sum(1 for node in proto.graph.node if node.domain)):
        known = {info.name: info for info in (*typed.graph.input, *typed.graph.value_info)}
        added = 0
        for node in typed.graph.node:
            fused = node.domain == "com.microsoft" and node.op_type == "MultiHeadAttention"
            if fused and node.input[0] in known and node.output[0] not in known:
                info = typed.graph.value_info.add()
                info.CopyFrom(known[node.input[0]])
                info.name = node.output[0]
                added += 1
        if not added:
            break
        typed = onnx.shape_inference.infer_shapes(typed)
    return typed


class _FeedReader:
    """onnxruntime's CalibrationDataReader protocol over an iterable of feeds, checked as they come."""

    def __init__(self, feeds: Iterable[Mapping[str, np.ndarray]], input_hw: tuple[int, int]) -> None:
        self._feeds: Iterator[Mapping[str, np.ndarray]] = iter(feeds)
        self._input_hw = input_hw

    def get_next(self) -> dict[str, np.ndarray] | None:
        feed = next(self._feeds, None)
        if feed is None:
            return None
        images = np.ascontiguousarray(feed["images"], dtype=np.float32)
        intrinsics = np.ascontiguousarray(feed["intrinsics"], dtype=np.float32)
        height, width = self._input_hw
        if images.ndim != 4 or images.shape[1:] != (3, height, width) or intrinsics.shape[1:] != (3, 3):
            raise ConfigError(f"calibration input of shape {images.shape}, expected (N, 3, {height}, "
                              f"{width}) and (N, 3, 3) intrinsics")  # fmt: skip
        return {"images": images, "intrinsics": intrinsics}

    def rewind(self) -> None:  # part of the protocol; one pass over the frames is all minmax needs
        raise ConfigError("the calibration frames can be read once")


def quantize_engine(
    float_engine: str | os.PathLike,
    output: str | os.PathLike,
    calibration: Iterable[Mapping[str, np.ndarray]],
    config: QuantizeConfig | None = None,
) -> Path:
    """Write the INT8 (QDQ) version of a float32 engine from `tinypose export`, metadata carried over.

    `calibration` yields feeds {"images": (N, 3, H, W), "intrinsics": (N, 3, 3)} prepared exactly as the
    service prepares a frame. The result's `tinypose.precision` is int8. Returns the output path.
    """
    import onnx

    config = config or QuantizeConfig()
    source = Path(float_engine)
    proto = onnx.load(str(source))
    metadata = {entry.key: entry.value for entry in proto.metadata_props}
    require_tinypose_engine(metadata, source)
    if any(init.data_type == onnx.TensorProto.FLOAT16 for init in proto.graph.initializer):
        raise ConfigError(f"{source}: float16 weight storage cannot be quantised; export it without "
                          "--fp16-weights")  # fmt: skip
    input_hw = (int(metadata["tinypose.input_height"]), int(metadata["tinypose.input_width"]))
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="tinypose-quantize-") as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        own_conv_biases(proto)
        onnx.save(with_tensor_types(proto), str(prepared))
        selected = nodes_to_quantize(proto, config.parts, config.float_layers)
        if not selected:
            raise ConfigError(f"{source}: no linear or convolution layer in the parts {list(config.parts)}")
        feeds = iter(calibration)
        first = next(feeds, None)
        if first is None:
            raise ConfigError("no calibration frames to quantise with")
        quantized = Path(tmp) / "quantized.onnx"
        _quantize_static(prepared, quantized, _FeedReader(itertools.chain([first], feeds), input_hw),
                         selected, config)  # fmt: skip
        result = onnx.load(str(quantized))
    metadata[PRECISION_KEY] = PRECISION_INT8
    del result.metadata_props[:]
    for key, value in metadata.items():
        result.metadata_props.add(key=key, value=value)
    result.producer_name = "tinydetr-pose"
    tmp_output = output.with_name(output.name + ".tmp")
    onnx.save(result, str(tmp_output))
    os.replace(tmp_output, output)
    return output


def _quantize_static(
    prepared: Path, quantized: Path, reader: _FeedReader, selected: list[str], config: QuantizeConfig
) -> None:
    """onnxruntime's quantize_static with this module's choices (see the module docstring)."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    methods = {
        "minmax": CalibrationMethod.MinMax,
        "entropy": CalibrationMethod.Entropy,
        "percentile": CalibrationMethod.Percentile,
    }
    # The quantiser advises on the root logger to run its pre-processing first; `with_tensor_types` is that
    # step here (onnxruntime's symbolic shape inference fails on this graph's reshapes), so it is muted.
    root_logger = logging.getLogger()
    level = root_logger.level
    root_logger.setLevel(logging.ERROR)
    try:
        quantize_static(
            str(prepared),
            str(quantized),
            reader,
            quant_format=QuantFormat.QDQ,
            op_types_to_quantize=list(QUANTIZED_OPS),
            nodes_to_quantize=selected,
            per_channel=config.per_channel,
            reduce_range=config.reduce_range,
            activation_type=QuantType.QInt8 if config.activation_type == "int8" else QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=methods[config.calibration_method],
            calibration_providers=["CPUExecutionProvider"],
            extra_options={
                "ActivationSymmetric": config.activation_symmetric,
                "CalibPercentile": config.percentile,
                "WeightSymmetric": True,
                # Only linear layers with a constant weight: never q k^T or the product with v.
                "MatMulConstBOnly": True,
                # A Q/DQ pair per consumer: a shared DQ (e.g. also read by a Shape) blocks the fusion.
                "DedicatedQDQPair": True,
                # DQ-MatMul with a float output runs as MatMulIntegerToFloat: no requantisation of the
                # residual stream, one rounding less.
                "OpTypesToExcludeOutputQuantization": ["MatMul", "Gemm"],
            },
        )
    finally:
        root_logger.setLevel(level)
