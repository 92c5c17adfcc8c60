"""INT8 export (`tinypose export --quantize int8 --calibration DATA`): the engine loads in onnxruntime and in
the service, says int8, runs onnxruntime's integer kernels, answers close to the float32 engine, and bad
options fail with one line."""

from __future__ import annotations

import argparse

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

import tinypose
from model import cli as model_cli
from model.config import tiny
from model.errors import CheckpointError, ConfigError, DatasetError
from model.export import export_onnx
from model.heads import reparam_boxes
from model.onnx_contract import PRECISION_KEY, parse_metadata
from model.quantize import (
    DEFAULT_PARTS,
    PARTS,
    QuantizeConfig,
    graph_part,
    nodes_to_quantize,
    quantize_engine,
)
from model.tinydetr_pose import build_model
from model.two_stage import encoder_proposals
from service.engine import Engine
from tests.bop_fixtures import make_bop_dataset
from training import export_command
from training.quantize_calibration import CalibrationFrames, pick_evenly

HEIGHT, WIDTH = 192, 256
CALIBRATION_SPLIT = "calib"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A BOP dataset made here: a calibration split and a different split to compare the engines on."""
    root = tmp_path_factory.mktemp("bop")
    make_bop_dataset(root, split=CALIBRATION_SPLIT, images_per_scene=4, image_hw=(120, 160), seed=1)
    make_bop_dataset(root, split="test", images_per_scene=2, image_hw=(120, 160), seed=2)
    return root


@pytest.fixture(scope="module")
def engines(dataset, tmp_path_factory):
    """(network, its float32 engine, their INT8 version): one untrained network with spread scores, poses
    and proposal boxes."""
    torch.manual_seed(0)
    model = build_model(tiny(group_detr=1)).eval()
    with torch.no_grad():  # distinct scores, so that the top-k ranking is not decided by rounding
        model.class_embed.weight.normal_(0.0, 0.1)
        model.pose_heads.depth_embed.layers[-1].weight.normal_(0.0, 0.05)
        model.pose_heads.center_embed.layers[-1].weight.normal_(0.0, 0.05)
        model.transformer.enc_out_bbox_embed[0].layers[-1].weight.normal_(0.0, 0.05)
    folder = tmp_path_factory.mktemp("engines")
    float_path = export_onnx(model, folder / "fp32.onnx", (HEIGHT, WIDTH), "test-q")  # the default target
    frames = CalibrationFrames(dataset, CALIBRATION_SPLIT, 3)
    config = model.config
    int8_path = quantize_engine(float_path, folder / "int8.onnx", frames((HEIGHT, WIDTH), config.image_mean,
                                                                         config.image_std))  # fmt: skip
    return model, float_path, int8_path


def comparison_frames(dataset, count: int = 2) -> list[dict[str, np.ndarray]]:
    return list(
        CalibrationFrames(dataset, "test", count)((HEIGHT, WIDTH), tiny().image_mean, tiny().image_std)
    )


def test_int8_engine_carries_its_precision_and_loads_in_the_service(engines):
    _, float_path, int8_path = engines
    meta = {p.key: p.value for p in onnx.load(str(int8_path)).metadata_props}
    assert meta[PRECISION_KEY] == "int8"
    assert meta["tinypose.attention"] == "fused"  # the float engine's metadata is carried over
    assert meta["tinypose.model_version"] == "test-q"
    float_meta = {p.key: p.value for p in onnx.load(str(float_path)).metadata_props}
    assert float_meta[PRECISION_KEY] == "float32"
    engine = Engine(int8_path, ["CPUExecutionProvider"])
    assert engine.metadata.precision == "int8"
    outputs = engine.run(*engine.dummy_inputs(batch=2))
    assert outputs.scores.shape == (2, 100) and np.isfinite(outputs.translations).all()


def test_int8_engine_runs_integer_kernels_and_keeps_the_decoder_float(engines, tmp_path):
    *_, int8_path = engines
    graph = onnx.load(str(int8_path)).graph
    dequantized = {out for node in graph.node if node.op_type == "DequantizeLinear" for out in node.output}
    consumers = [n for n in graph.node if dequantized.intersection(n.input) and n.op_type != "Identity"]
    quantized_parts = {graph_part(n.name) for n in consumers}
    assert quantized_parts == set(QuantizeConfig().parts)  # decoder, heads and decoding stay float
    options = ort.SessionOptions()
    options.optimized_model_filepath = str(tmp_path / "optimized.onnx")
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
    ort.InferenceSession(str(int8_path), options, providers=["CPUExecutionProvider"])
    optimized = onnx.load(str(tmp_path / "optimized.onnx")).graph
    ops = [node.op_type for node in optimized.node]
    # Every encoder linear layer (qkv, proj, fc1, fc2 of each block) and every convolution is integer; a
    # DequantizeLinear left before a float Conv or MatMul would mean dequantising weights on each run.
    blocks = tiny().encoder.depth
    assert ops.count("MatMulIntegerToFloat") == 4 * blocks
    assert ops.count("QLinearConv") == sum(1 for n in graph.node if n.op_type == "Conv")
    producers = {out: node.op_type for node in optimized.node for out in node.output}
    float_heavy = [n for n in optimized.node if n.op_type in ("Conv", "MatMul", "FusedMatMul", "Gemm")]
    assert not [n.name for n in float_heavy if any(producers.get(i) == "DequantizeLinear" for i in n.input)]


# Every encoder token is a candidate query: the proposal features it gives the float class and box heads
# (the input of this node) and its class logits (this node's Add), all taken before the top-k that picks
# the decoder's queries, so a rank swap between the engines can never pair two unrelated queries.
PROPOSAL_CLASS_MATMUL = "/network/transformer/enc_out_class_embed.0/MatMul"
PROPOSAL_CLASS_ADD = "/network/transformer/enc_out_class_embed.0/Add"


def token_session(path) -> ort.InferenceSession:
    """The engine with the per-token proposal features and logits as two extra outputs, on one thread (the
    same summation order on every run)."""
    proto = onnx.load(str(path))
    by_name = {node.name: node for node in proto.graph.node}
    for tensor in (by_name[PROPOSAL_CLASS_MATMUL].input[0], by_name[PROPOSAL_CLASS_ADD].output[0]):
        proto.graph.output.append(onnx.helper.make_tensor_value_info(tensor, onnx.TensorProto.FLOAT, None))
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    return ort.InferenceSession(proto.SerializeToString(), options, providers=["CPUExecutionProvider"])


def token_boxes(model, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(tokens, 4) pixel cxcywh boxes that the network's float proposal box head gives every token, and the
    anchors they are regressed from."""
    level = (HEIGHT // 16, WIDTH // 16)  # the tiny model's single P4 level
    proposals, _ = encoder_proposals([level], model.config.two_stage_proposal_size, torch.float32, "cpu")
    with torch.no_grad():
        deltas = model.transformer.enc_out_bbox_embed[0](torch.from_numpy(features[0]))
        boxes = reparam_boxes(deltas, proposals)
    pixels = np.array([WIDTH, HEIGHT, WIDTH, HEIGHT], dtype=np.float32)
    return boxes.numpy() * pixels, proposals.numpy() * pixels


def int8_deviation(engines, dataset) -> list[dict[str, float]]:
    """Per comparison frame: correlation of the INT8 engine's per-token class logits with the float32
    engine's, their median absolute difference as a fraction of the logits' range, and the median absolute
    error of the proposal boxes over all tokens, in pixels and as a fraction of the range of the float
    boxes' offsets from their anchors (what the head regresses)."""
    model, float_path, int8_path = engines
    sessions = [token_session(float_path), token_session(int8_path)]
    found = []
    for feed in comparison_frames(dataset):
        (*_, f32, l32), (*_, f8, l8) = (session.run(None, feed) for session in sessions)
        (b32, anchors), (b8, _) = token_boxes(model, f32), token_boxes(model, f8)
        box_error = float(np.median(np.abs(b8 - b32)))
        found.append({
            "logit_correlation": float(np.corrcoef(l32.ravel(), l8.ravel())[0, 1]),
            "logit_median_error": float(np.median(np.abs(l8 - l32)) / np.ptp(l32)),
            "box_median_px": box_error,
            "box_median_error": box_error / float(np.ptp(b32 - anchors)),
        })  # fmt: skip
    return found


def test_int8_outputs_are_close_to_float32(engines, dataset):
    """Over all tokens, so one reranked detection cannot decide it. Bounds from 8-bit steps: one step is
    1/255 of a tensor's calibrated range (0.4 %, 7-bit weights 0.8 %); rounding errors of the 24 quantised
    encoder layers add like a random walk, to a few steps at the encoder's output. Bounds: median errors
    below 2 % of the range (five 8-bit steps) for logits and box offsets, logit correlation >= 0.99.
    Measured on this network and on three other seeds: correlation 0.9965 to 0.9987, median logit error
    0.4 to 0.6 % of the range, median box error 0.7 % (0.04 px). Full-range 8-bit weights (no
    reduce_range) on AVX2 without VNNI, which saturates, gave correlations down to 0.93; a wrong scale or
    zero point decorrelates the logits entirely."""
    for stats in int8_deviation(engines, dataset):
        assert stats["logit_correlation"] >= 0.99, stats
        assert stats["logit_median_error"] < 0.02, stats
        assert stats["box_median_error"] < 0.02, stats


def test_float_layers_keep_their_nodes_out_of_the_selection(engines):
    _, float_path, _ = engines
    proto = onnx.load(str(float_path))
    every = nodes_to_quantize(proto, DEFAULT_PARTS)
    kept = nodes_to_quantize(proto, DEFAULT_PARTS, ("/mlp/fc2/",))
    assert len(every) - len(kept) == tiny().encoder.depth
    assert not [name for name in kept if "/mlp/fc2/" in name]


def test_precision_and_attention_metadata_are_validated():
    base = {
        "tinypose.format_version": "1", "tinypose.class_names": '["a"]', "tinypose.input_height": "64",
        "tinypose.input_width": "64", "tinypose.image_mean": "[0, 0, 0]", "tinypose.image_std": "[1, 1, 1]",
        "tinypose.num_select": "10", "tinypose.pad_rgb": "[0, 0, 0]",
    }  # fmt: skip
    assert parse_metadata(base, "x.onnx").precision == "float32"  # engines without the key
    assert parse_metadata({**base, PRECISION_KEY: "int8"}, "x.onnx").precision == "int8"
    with pytest.raises(CheckpointError, match="tinypose.precision"):
        parse_metadata({**base, PRECISION_KEY: "int4"}, "x.onnx")
    assert parse_metadata(base, "x.onnx").attention is None  # engines from before tinypose.attention
    assert parse_metadata({**base, "tinypose.attention": "fused"}, "x.onnx").attention == "fused"
    with pytest.raises(CheckpointError, match="tinypose.attention"):
        parse_metadata({**base, "tinypose.attention": "flash"}, "x.onnx")


def test_parts_and_calibration_frames(dataset):
    assert graph_part("/network/backbone.0/encoder/blocks.3/attn/MultiHeadAttention") == "encoder attention"
    assert graph_part("/network/backbone.0/encoder/blocks.0/mlp/fc1/MatMul") == "encoder MLP"
    assert graph_part("/network/backbone.0/projector/stages.0/stages.0.0/cv1/conv/Conv") == "projector"
    assert graph_part("/network/transformer/decoder/layers.1/cross_attn/GridSample") == "decoder"
    assert graph_part("/network/pose_heads/depth_embed/layers.1/MatMul") == "heads"
    assert graph_part("/network/MatMul_1") == "decoding" and graph_part("/TopK") == "decoding"
    assert graph_part("BiasGelu_token_3", "/network/backbone.0/encoder/blocks.2/mlp/act/Mul_1_output_0") == (
        "encoder MLP"
    )
    assert set(PARTS) >= set(QuantizeConfig().parts)
    assert pick_evenly(3, 8) == [0, 4, 7] and pick_evenly(9, 4) == [0, 1, 2, 3]
    (feed,) = list(CalibrationFrames(dataset, CALIBRATION_SPLIT, 1)((HEIGHT, WIDTH), (0, 0, 0), (1, 1, 1)))
    assert feed["images"].shape == (1, 3, HEIGHT, WIDTH) and feed["images"].dtype == np.float32
    assert feed["intrinsics"].shape == (1, 3, 3)
    with pytest.raises(ConfigError, match="quantised parts"):
        QuantizeConfig(parts=("everything",))
    with pytest.raises(ConfigError, match="percentile"):
        QuantizeConfig(calibration_method="percentile", percentile=101.0)
    with pytest.raises(ConfigError, match="float layer pattern"):
        QuantizeConfig(float_layers=("blocks.[",))
    with pytest.raises(DatasetError):
        CalibrationFrames(dataset, "no_such_split", 4)


def export_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    subparsers = parser.add_subparsers(dest="command")
    model_cli.register(subparsers)
    export_command.register(subparsers)
    return parser


@pytest.mark.parametrize(
    ("extra", "error", "message"),
    [
        ([], ConfigError, "--calibration DATA"),
        (
            ["--calibration", "{root}", "--calibration-split", "calib", "--fp16-weights"],
            ConfigError,
            "--fp16-weights",
        ),
        (
            ["--calibration", "{root}", "--calibration-split", "calib", "--target", "tensorrt"],
            ConfigError,
            "TensorRT does not take",
        ),
        (["--calibration", "{root}/missing"], DatasetError, "not found"),
        (["--calibration", "{root}", "--calibration-images", "0"], ConfigError, "calibration-images"),
    ],
)
def test_bad_quantize_options_fail_before_exporting(dataset, tmp_path, extra, error, message):
    output = tmp_path / "x.onnx"
    argv = ["export", "--random-init", "--output", str(output), "--quantize", "int8"]
    argv += [item.format(root=dataset) for item in extra]
    args = export_parser().parse_args(argv)
    with pytest.raises(error, match=message):
        args.run(args)
    assert not output.exists()


def test_calibration_without_quantize_is_refused_in_one_line(dataset, tmp_path, capsys):
    argv = ["export", "--random-init", "--output", str(tmp_path / "x.onnx"), "--calibration", str(dataset)]
    assert tinypose.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "--quantize int8" in err and len(err.splitlines()) == 1
