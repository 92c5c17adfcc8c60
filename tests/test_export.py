"""ONNX export: parity with PyTorch for both targets (onnxruntime, the default, and tensorrt), dynamic batch,
metadata, the TensorRT-8.5 op set of the tensorrt target, and the CLI commands."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from model import cli
from model.config import PoseHeadConfig, tiny
from model.errors import ConfigError
from model.export import TARGETS, default_intrinsics, export_onnx, graph_ops, unsupported_ops
from model.onnx_contract import OUTPUT_NAMES
from model.postprocess import DetectionModel
from model.tinydetr_pose import build_model

HEIGHT, WIDTH = 192, 256


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """(network, {target: engine}): one network exported for both targets, onnxruntime by the default."""
    torch.manual_seed(0)
    model = build_model(tiny(group_detr=1)).eval()
    with torch.no_grad():  # spread the untrained scores so that top-k ranks are not decided by rounding
        model.class_embed.weight.normal_(0.0, 0.1)
        model.pose_heads.depth_embed.layers[-1].weight.normal_(0.0, 0.05)
        model.pose_heads.center_embed.layers[-1].weight.normal_(0.0, 0.05)
    folder = tmp_path_factory.mktemp("onnx")
    engines = {
        "onnxruntime": export_onnx(model, folder / "default.onnx", (HEIGHT, WIDTH), "test-7"),
        "tensorrt": export_onnx(model, folder / "trt.onnx", (HEIGHT, WIDTH), "test-7", target="tensorrt"),
    }
    return model, engines


def inputs(batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(batch)
    images = torch.randn(batch, 3, HEIGHT, WIDTH, generator=generator)
    intrinsics = torch.stack([default_intrinsics(HEIGHT, WIDTH, 250.0 + 100 * i) for i in range(batch)])
    intrinsics[:, 0, 2] += 7.0  # an off-centre principal point
    return images, intrinsics


def engine_and_torch_outputs(
    model: torch.nn.Module, path: Path, images: torch.Tensor, intrinsics: torch.Tensor
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The exported engine's outputs and the PyTorch model's (through the same top-k), by output name."""
    with torch.no_grad():
        torch_outputs = DetectionModel(model, 100)(images, intrinsics)
    expected = {name: value.numpy() for name, value in zip(OUTPUT_NAMES, torch_outputs, strict=True)}
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {"images": images.numpy(), "intrinsics": intrinsics.numpy()}
    return dict(zip(OUTPUT_NAMES, session.run(None, feeds), strict=True)), expected


@pytest.mark.parametrize("target", ["onnxruntime", "tensorrt"])
@pytest.mark.parametrize("batch", [1, 2])
def test_onnxruntime_matches_pytorch(exported, batch, target):
    model, engines = exported
    path = engines[target]
    images, intrinsics = inputs(batch)
    got, expected = engine_and_torch_outputs(model, path, images, intrinsics)
    assert got["boxes"].shape == (batch, 100, 4) and got["labels"].dtype == np.int64
    np.testing.assert_array_equal(got["labels"], expected["labels"])
    np.testing.assert_allclose(got["scores"], expected["scores"], atol=1e-4)
    np.testing.assert_allclose(got["boxes"], expected["boxes"], atol=1e-4)
    np.testing.assert_allclose(got["rotations"], expected["rotations"], atol=1e-4)
    np.testing.assert_allclose(got["translations"], expected["translations"], rtol=1e-4, atol=1e-7)


def test_box_relative_depth_exports_with_the_same_translations(tmp_path):
    torch.manual_seed(0)
    model = build_model(tiny(group_detr=1, pose=PoseHeadConfig(depth_from_box=True))).eval()
    with torch.no_grad():
        model.pose_heads.depth_embed.layers[-1].weight.normal_(0.0, 0.05)
        model.bbox_embed.layers[-1].weight.normal_(0.0, 0.05)  # boxes of different sizes
    path = export_onnx(model, tmp_path / "box_depth.onnx", (HEIGHT, WIDTH), "box-depth", target="tensorrt")
    assert unsupported_ops(onnx.load(str(path))) == set()
    images, intrinsics = inputs(2)
    got, expected = engine_and_torch_outputs(model, path, images, intrinsics)
    np.testing.assert_allclose(got["translations"], expected["translations"], rtol=1e-4, atol=1e-7)
    assert np.std(np.log(got["translations"][..., 2])) > 0.01  # depth does follow the box sizes


def test_the_default_target_fuses_attention_and_the_tensorrt_one_is_deployable(exported):
    _, engines = exported
    default = onnx.load(str(engines["onnxruntime"]))
    assert "MultiHeadAttention" in graph_ops(default)
    assert {p.key: p.value for p in default.metadata_props}["tinypose.attention"] == "fused"
    proto = onnx.load(str(engines["tensorrt"]))
    assert {p.key: p.value for p in proto.metadata_props}["tinypose.attention"] == "standard"
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) == 17
    assert {o.domain for o in proto.opset_import} <= {"", "ai.onnx"}
    assert unsupported_ops(proto) == set()


def test_a_tensorrt_export_fails_on_an_op_tensorrt_cannot_parse(monkeypatch, tmp_path):
    from model import export

    monkeypatch.setattr(export, "TENSORRT_85_OPS", export.TENSORRT_85_OPS - {"GridSample"})
    torch.manual_seed(0)
    model = build_model(tiny(group_detr=1)).eval()
    with pytest.raises(ConfigError, match="TensorRT 8.5 cannot parse: GridSample"):
        export_onnx(model, tmp_path / "x.onnx", (HEIGHT, WIDTH), target="tensorrt")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("target", ["onnxruntime", "tensorrt"])
def test_graph_carries_metadata(exported, target):
    model, engines = exported
    proto = onnx.load(str(engines[target]))
    assert [i.name for i in proto.graph.input] == ["images", "intrinsics"]
    assert [o.name for o in proto.graph.output] == list(OUTPUT_NAMES)
    assert proto.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["tinypose.format_version"] == "1"
    assert meta["tinypose.model_version"] == "test-7"
    assert json.loads(meta["tinypose.class_names"]) == list(model.config.class_names)
    assert (meta["tinypose.input_height"], meta["tinypose.input_width"]) == (str(HEIGHT), str(WIDTH))
    assert json.loads(meta["tinypose.image_mean"]) == list(model.config.image_mean)
    assert json.loads(meta["tinypose.image_std"]) == list(model.config.image_std)
    assert meta["tinypose.num_select"] == "100"
    assert len(json.loads(meta["tinypose.pad_rgb"])) == 3
    assert json.loads(meta["tinypose.config"])["input_height"] == HEIGHT


def run_command(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.run(args)


def attention_of(path: Path) -> str:
    return {p.key: p.value for p in onnx.load(str(path)).metadata_props}["tinypose.attention"]


def test_export_command_random_init(tmp_path, capsys):
    output = tmp_path / "x.onnx"
    argv = ["export", "--random-init", "--output", str(output), "--height", "192", "--width", "256"]
    assert run_command(argv) == 0
    assert "target onnxruntime" in capsys.readouterr().out
    assert attention_of(output) == "fused"  # the default: the onnxruntime-optimised graph
    session = ort.InferenceSession(str(output), providers=["CPUExecutionProvider"])
    images, intrinsics = inputs(1)
    scores, labels, boxes, rotations, translations = session.run(
        None, {"images": images.numpy(), "intrinsics": intrinsics.numpy()}
    )
    assert (
        scores.shape == (1, 100) and rotations.shape == (1, 100, 3, 3) and translations.shape == (1, 100, 3)
    )
    assert np.all(translations[..., 2] > 0)


def test_export_command_targets_and_the_deprecated_flag(tmp_path, capsys):
    import tinypose

    size = ["--random-init", "--height", "192", "--width", "256"]
    trt = tmp_path / "trt.onnx"
    assert run_command(["export", *size, "--target", "tensorrt", "--output", str(trt)]) == 0
    assert "target tensorrt" in capsys.readouterr().out
    assert attention_of(trt) == "standard" and unsupported_ops(trt) == set()
    fused = tmp_path / "fused.onnx"
    assert run_command(["export", *size, "--fused-attention", "--output", str(fused)]) == 0
    assert "deprecated" in capsys.readouterr().err
    assert attention_of(fused) == "fused"
    both = ["--fused-attention", "--target", "tensorrt"]
    assert tinypose.main(["export", *size, *both, "--output", str(tmp_path / "x.onnx")]) == 2
    assert "--fused-attention (deprecated) means --target onnxruntime" in capsys.readouterr().err
    assert not (tmp_path / "x.onnx").exists()


def test_the_engine_saved_with_its_inference_checkpoint_equals_one_exported_from_it_later(tmp_path, capsys):
    from model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    config = tiny(group_detr=3)
    with torch.no_grad():  # biases away from float16's grid, so that the storage's rounding would show
        model = build_model(config).eval()
        model.class_embed.bias.normal_(0.0, 0.1)
    save_checkpoint(tmp_path / "train.pt", model, config, {"obj_ids": list(range(1, 22))})
    size = ["--height", "192", "--width", "256", "--fp16-weights"]
    first, slim, again = tmp_path / "first.onnx", tmp_path / "slim.pt", tmp_path / "again.onnx"
    argv = ["export", "--weights", str(tmp_path / "train.pt"), *size, "--output", str(first)]
    assert run_command([*argv, "--save-inference-checkpoint", str(slim)]) == 0
    assert run_command(["export", "--weights", str(slim), *size, "--output", str(again)]) == 0
    capsys.readouterr()
    protos = [onnx.load(str(path)) for path in (first, again)]
    weights = [{i.name: onnx.numpy_helper.to_array(i) for i in proto.graph.initializer} for proto in protos]
    assert weights[0].keys() == weights[1].keys()
    for name, value in weights[0].items():
        np.testing.assert_array_equal(value, weights[1][name], err_msg=name)
    metadata = [{p.key: p.value for p in proto.metadata_props} for proto in protos]
    assert metadata[0] == metadata[1]


def test_export_help_names_the_targets_and_the_default(capsys):
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(dest="command"))
    with pytest.raises(SystemExit):
        parser.parse_args(["export", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"--target {{{','.join(TARGETS)}}}" in text
    assert "(default: onnxruntime)" in text and "tensorrt: for Jetson" in text


def test_info_command(capsys):
    assert run_command(["info", "--height", "192", "--width", "256"]) == 0
    out = capsys.readouterr().out
    assert "11,999,831" in out  # 21 classes, 13 groups, with pose heads
    assert "9,236,075" in out
    assert "GFLOPs (= 2 x MAC)" in out and "GMACs" in out


def test_float16_weight_storage_halves_the_file_and_keeps_the_outputs(exported, tmp_path):
    model, engines = exported
    full_path = engines["onnxruntime"]  # as the bundled engine: fused attention, float16 storage
    onnx_model = onnx.load(str(full_path))
    from model.export import store_weights_as_float16

    converted = store_weights_as_float16(onnx_model)
    half_path = tmp_path / "half.onnx"
    onnx.save(onnx_model, str(half_path))
    assert converted > 50
    assert half_path.stat().st_size < 0.55 * full_path.stat().st_size
    images, intrinsics = inputs(1)
    feeds = {"images": images.numpy(), "intrinsics": intrinsics.numpy()}
    full = ort.InferenceSession(str(full_path), providers=["CPUExecutionProvider"]).run(None, feeds)
    half = ort.InferenceSession(str(half_path), providers=["CPUExecutionProvider"]).run(None, feeds)
    names = [o.name for o in onnx_model.graph.output]
    full, half = dict(zip(names, full, strict=True)), dict(zip(names, half, strict=True))
    assert half["scores"].dtype == np.float32 and half["translations"].dtype == np.float32
    # Only the rounding of the weights differs: the best detection stays and its pose barely moves.
    assert half["labels"][0, 0] == full["labels"][0, 0]
    np.testing.assert_allclose(half["scores"][0, :5], full["scores"][0, :5], atol=2e-2)
    np.testing.assert_allclose(half["translations"][0, 0], full["translations"][0, 0], rtol=2e-2)


def test_validate_needs_the_checkpoint(tmp_path, capsys):
    import tinypose

    code = tinypose.main(
        ["export", "--random-init", "--output", str(tmp_path / "x.onnx"), "--validate", "data"]
    )
    assert code == 2
    assert "--validate compares the engine with its checkpoint" in capsys.readouterr().err
