"""The onnxruntime target (the default export): encoder attention as com.microsoft.MultiHeadAttention, the
same answers as the tensorrt target's standard graph, served by the service."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def engines(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from model.config import preset
    from model.export import export_onnx
    from model.tinydetr_pose import TinyDETRPose

    torch.manual_seed(0)
    model = TinyDETRPose(preset("tiny").replace(input_height=192, input_width=256)).eval()
    out = tmp_path_factory.mktemp("fused")
    standard = export_onnx(model, out / "standard.onnx", target="tensorrt")
    fused = export_onnx(model, out / "fused.onnx")  # the default target, onnxruntime
    return standard, fused


def _run(path: Path, images: np.ndarray, intrinsics: np.ndarray) -> list[np.ndarray]:
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(None, {"images": images, "intrinsics": intrinsics})


def test_fused_export_holds_one_attention_op_per_encoder_block_and_says_so(engines) -> None:
    standard, fused = engines
    ops = [node.op_type for node in onnx.load(str(fused)).graph.node]
    assert ops.count("MultiHeadAttention") == 6  # the six ViT-tiny blocks, window and global
    assert "MultiHeadAttention" not in [node.op_type for node in onnx.load(str(standard)).graph.node]
    meta = {p.key: p.value for p in onnx.load(str(fused)).metadata_props}
    assert meta["tinypose.attention"] == "fused"
    assert {p.key: p.value for p in onnx.load(str(standard)).metadata_props}[
        "tinypose.attention"
    ] == "standard"


def test_fused_export_answers_as_the_standard_one(engines) -> None:
    from model.export import default_intrinsics

    standard, fused = engines
    rng = np.random.default_rng(0)
    images = rng.standard_normal((2, 3, 192, 256)).astype(np.float32)  # batch 2: the dynamic axis works
    intrinsics = np.repeat(default_intrinsics(192, 256)[None].numpy(), 2, axis=0)
    for a, b in zip(_run(standard, images, intrinsics), _run(fused, images, intrinsics), strict=True):
        np.testing.assert_allclose(a.astype(np.float64), b.astype(np.float64), atol=1e-4)


@pytest.mark.parametrize("which", ["tensorrt", "onnxruntime"])
def test_the_service_serves_both_targets(engines, which: str) -> None:
    from model.export import default_intrinsics
    from service.engine import load_engine

    standard, fused = engines
    engine = load_engine(fused if which == "onnxruntime" else standard, ["CPUExecutionProvider"], spin=False)
    assert engine.metadata.input_hw == (192, 256)
    images = np.zeros((1, 3, 192, 256), np.float32)
    outputs = engine.run(images, default_intrinsics(192, 256)[None].numpy())
    assert np.isfinite(outputs.translations).all()
    assert engine.metadata.attention == ("fused" if which == "onnxruntime" else "standard")


def test_a_fused_engine_under_tensorrt_is_named_at_start_up(engines) -> None:
    """TensorRT cannot build the fused op; onnxruntime would quietly run the attention elsewhere."""
    from service.engine import load_engine, provider_mismatch

    standard, fused = engines
    fused_meta = load_engine(fused, ["CPUExecutionProvider"], spin=False).metadata
    standard_meta = load_engine(standard, ["CPUExecutionProvider"], spin=False).metadata
    on_jetson = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
    assert "--target tensorrt" in provider_mismatch(fused_meta, on_jetson)
    assert provider_mismatch(standard_meta, on_jetson) is None
    assert provider_mismatch(fused_meta, ["CPUExecutionProvider"]) is None
    assert provider_mismatch(fused_meta, ["CUDAExecutionProvider", "CPUExecutionProvider"]) is None


def test_the_deprecated_boolean_still_picks_the_graph() -> None:
    from model.errors import ConfigError
    from model.export import resolve_target

    with pytest.warns(DeprecationWarning, match="target="):
        assert resolve_target(None, fused_attention=True) == "onnxruntime"
    with pytest.warns(DeprecationWarning):
        assert resolve_target(None, fused_attention=False) == "tensorrt"
    assert resolve_target(None) == "onnxruntime"
    with pytest.raises(ConfigError, match="contradicts"), pytest.warns(DeprecationWarning):
        resolve_target("tensorrt", fused_attention=True)
    with pytest.raises(ConfigError, match="onnxruntime or tensorrt"):
        resolve_target("openvino")
