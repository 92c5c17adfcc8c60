"""The network: LW-DETR-tiny's exact parameter count and state-dict keys, output shapes, groups, decoding."""

from __future__ import annotations

import math

import pytest
import torch

from model import camera, geometry
from model.config import PoseHeadConfig, tiny
from model.export import default_intrinsics
from model.flops import count_parameters, cpu_attention_flop_mapping
from model.tinydetr_pose import build_model

COCO_CONFIG = tiny(num_classes=91, class_names=tuple(f"coco_{i}" for i in range(91)))
OUTPUT_KEYS = (
    "pred_logits",
    "pred_boxes",
    "pred_rot6d",
    "pred_rotations",
    "pred_centers",
    "pred_log_depth",
    "pred_translations",
)


@pytest.fixture(scope="module")
def coco_model():
    torch.manual_seed(0)
    return build_model(COCO_CONFIG)


def test_detection_part_has_lwdetr_tiny_parameter_count(coco_model):
    counts = count_parameters(coco_model)
    assert counts.detection_training == 12_052_002  # LW-DETR-tiny, 91 classes, 13 groups
    assert counts.detection_inference == 9_072_366  # the same network built with group_detr=1
    assert counts.pose_heads == 3 * (256 * 256 + 256) + 257 * (6 + 2 + 1)


def test_inference_count_equals_a_single_group_build():
    single = build_model(COCO_CONFIG.replace(group_detr=1))
    assert count_parameters(single).training == count_parameters(build_model(COCO_CONFIG)).inference


@pytest.mark.parametrize("tokens", [100, 1600])  # a window (explicit product), the global 640x640 (SDPA)
@pytest.mark.parametrize("grad", [True, False])
def test_attention_flops_are_counted_whichever_kernel_runs(tokens: int, grad: bool) -> None:
    """The FLOP floors and bounds of the benchmarks count attention's QK^T and AV, also when SDPA runs
    the CPU flash kernel that torch's FLOP registry does not know."""
    from torch.utils.flop_counter import FlopCounterMode

    from model.vit import CAEAttention

    dim = 192
    attention = CAEAttention(dim, num_heads=12)
    x = torch.zeros(2, tokens, dim)
    counter = FlopCounterMode(display=False, custom_mapping=cpu_attention_flop_mapping())
    with counter, torch.set_grad_enabled(grad):
        attention(x)
    projections = 2 * 2 * tokens * dim * (3 * dim + dim)  # qkv and proj, 2 x MAC, batch 2
    products = 2 * 2 * 2 * tokens * tokens * dim  # QK^T and AV over all heads, 2 x MAC, batch 2
    assert counter.get_total_flops() == projections + products


def test_state_dict_keys_and_shapes_are_lwdetrs(coco_model, lwdetr_tiny_shapes):
    ours = {k: tuple(v.shape) for k, v in coco_model.state_dict().items()}
    expected = lwdetr_tiny_shapes
    assert len(expected) == 381
    assert {k: ours[k] for k in expected if k in ours} == expected
    assert sorted(set(ours) - set(expected)) == sorted(k for k in ours if k.startswith("pose_heads."))


def test_initialisation_follows_lwdetr(coco_model):
    state = coco_model.state_dict()
    assert torch.allclose(state["class_embed.bias"], torch.full((91,), -4.59512), atol=1e-4)
    assert torch.count_nonzero(state["bbox_embed.layers.2.weight"]) == 0
    assert torch.count_nonzero(state["refpoint_embed.weight"]) == 0
    assert torch.equal(state["transformer.enc_out_class_embed.7.weight"], state["class_embed.weight"])
    assert torch.count_nonzero(state["transformer.decoder.layers.0.cross_attn.attention_weights.weight"]) == 0
    gamma = state["backbone.0.encoder.blocks.3.gamma_1"]
    assert torch.allclose(gamma, torch.full_like(gamma, 0.1))


def make_inputs(batch: int, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    images = torch.randn(batch, 3, height, width)
    intrinsics = torch.stack([default_intrinsics(height, width, 300.0 + 50 * i) for i in range(batch)])
    return images, intrinsics


def test_training_forward_returns_all_groups():
    torch.manual_seed(0)
    model = build_model(tiny(group_detr=3)).train()
    outputs = model(*make_inputs(1, 192, 256))
    assert outputs["pred_logits"].shape == (1, 300, 21)
    assert outputs["pred_rotations"].shape == (1, 300, 3, 3)
    assert len(outputs["aux_outputs"]) == 2
    assert set(outputs["aux_outputs"][0]) == set(OUTPUT_KEYS)
    assert outputs["enc_outputs"]["pred_boxes"].shape == (1, 300, 4)
    loss = sum(outputs[k].sum() for k in ("pred_logits", "pred_boxes", "pred_rot6d", "pred_log_depth"))
    loss.backward()
    assert model.query_feat.weight.grad[200:].abs().sum() > 0  # the last group's queries are trained


def test_groups_do_not_see_each_other():
    torch.manual_seed(0)
    model = build_model(tiny(group_detr=2)).train()
    inputs = make_inputs(1, 192, 256)
    with torch.no_grad():
        before = model(*inputs)["pred_logits"]
        model.query_feat.weight[100:] += 1.0
        after = model(*inputs)["pred_logits"]
    assert torch.allclose(after[:, :100], before[:, :100], atol=1e-6)  # group 0 is unaffected
    assert not torch.allclose(after[:, 100:], before[:, 100:], atol=1e-3)  # group 1 did change


@pytest.mark.parametrize("height,width", [(192, 256), (256, 192)])
def test_eval_forward_any_multiple_of_64(height, width):
    torch.manual_seed(0)
    model = build_model().eval()
    images, intrinsics = make_inputs(2, height, width)
    with torch.no_grad():
        outputs = model(images, intrinsics)
    shapes = {k: tuple(outputs[k].shape) for k in OUTPUT_KEYS}
    assert shapes["pred_logits"] == (2, 100, 21)
    assert shapes["pred_boxes"] == (2, 100, 4)
    assert shapes["pred_rot6d"] == (2, 100, 6)
    assert shapes["pred_log_depth"] == (2, 100)
    assert shapes["pred_translations"] == (2, 100, 3)
    # decoding: the translation projects onto the predicted centre, at the focal-rescaled depth
    t = outputs["pred_translations"].double()
    K = intrinsics.double()
    uv = torch.einsum("bij,bqj->bqi", K, t)
    uv = uv[..., :2] / uv[..., 2:]
    centre = outputs["pred_centers"].double() * torch.tensor([width, height], dtype=torch.float64)
    assert torch.allclose(uv, centre, atol=1e-3)
    depth = outputs["pred_log_depth"].double().exp() * geometry.focal_length(K)[:, None] / 1000.0
    assert torch.allclose(t[..., 2], depth, rtol=1e-5)
    R = outputs["pred_rotations"].double()
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    assert torch.allclose(R @ R.transpose(-1, -2), eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(2, 100, dtype=torch.float64), atol=1e-5)


def test_box_relative_depth_is_the_pinhole_size_over_the_box():
    # an object 0.2 m across spanning sqrt(80 * 125) = 100 px under f = 500 px lies at 500 * 0.2 / 100 = 1 m
    boxes = torch.tensor([[0.5, 0.5, 80 / 320, 125 / 256]])
    log_depth = geometry.log_depth_from_box(torch.tensor([math.log(0.2)]), boxes, (256, 320), 1000.0)
    K = torch.tensor([[[500.0, 0.0, 160.0], [0.0, 500.0, 128.0], [0.0, 0.0, 1.0]]])
    t_z = log_depth.exp() * geometry.focal_length(K) / 1000.0
    assert torch.allclose(t_z, torch.tensor([1.0]), rtol=1e-6)
    # a degenerate box stays finite
    assert torch.isfinite(
        geometry.log_depth_from_box(torch.zeros(1), torch.zeros(1, 4), (256, 320), 1e3)
    ).all()


def test_box_relative_depth_reads_the_predicted_box_and_does_not_train_it():
    torch.manual_seed(0)
    model = build_model(tiny(group_detr=1, pose=PoseHeadConfig(depth_from_box=True))).train()
    height, width = 192, 256
    images, intrinsics = make_inputs(2, height, width)
    outputs = model(images, intrinsics)
    boxes = outputs["pred_boxes"].detach().double()
    box_pixels = torch.sqrt(boxes[..., 2] * width * boxes[..., 3] * height)
    # the fresh head predicts 13 cm across every box: t_z = f * 0.13 / b
    expected = geometry.focal_length(intrinsics.double())[:, None] * 0.13 / box_pixels
    assert torch.allclose(outputs["pred_translations"][..., 2].double(), expected, rtol=1e-4)
    outputs["pred_log_depth"].sum().backward()
    assert model.pose_heads.depth_embed.layers[-1].bias.grad.abs().sum() > 0
    box_grad = model.bbox_embed.layers[-1].weight.grad
    assert box_grad is None or torch.count_nonzero(box_grad) == 0  # depth errors never move the box


def test_allocentric_rotation_is_made_egocentric():
    torch.manual_seed(0)
    model = build_model().eval()
    images, intrinsics = make_inputs(1, 192, 256)
    with torch.no_grad():
        outputs = model(images, intrinsics)
    R_allo = geometry.rot6d_to_matrix(outputs["pred_rot6d"]).double().numpy()
    t = outputs["pred_translations"].double().numpy()
    expected = camera.allocentric_to_egocentric(R_allo, t)
    assert abs(expected - outputs["pred_rotations"].double().numpy()).max() < 1e-5


def test_too_small_input_is_refused():
    model = build_model().eval()
    with pytest.raises(ValueError, match="num_queries"):
        model(*make_inputs(1, 128, 128))
