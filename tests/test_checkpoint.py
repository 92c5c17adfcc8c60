"""Our checkpoint format, and importing (fabricated) LW-DETR and CAEv2 checkpoints."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
import torch

from model import cli
from model.checkpoint import load_model, read_checkpoint, save_checkpoint
from model.config import tiny
from model.errors import CheckpointError, ConfigError
from model.lwdetr_import import CLASS_HEAD_KEY, import_checkpoint
from model.tinydetr_pose import build_model


def fabricated_lwdetr_state(shapes: dict[str, tuple[int, ...]]) -> dict[str, torch.Tensor]:
    """The 381 official keys with their shapes, filled with random values."""
    generator = torch.Generator().manual_seed(123)
    state = {}
    for key, shape in shapes.items():
        if key.endswith("num_batches_tracked"):
            state[key] = torch.tensor(1000 + len(state), dtype=torch.long)
        else:
            state[key] = torch.randn(shape, generator=generator)
    return state


@pytest.fixture(scope="module")
def lwdetr_file(tmp_path_factory, lwdetr_tiny_shapes) -> Path:
    path = tmp_path_factory.mktemp("lwdetr") / "LWDETR_tiny_60e_coco.pth"
    args = argparse.Namespace(num_classes=91, group_detr=13, dec_layers=3, two_stage=True, lr=1e-4)
    torch.save({"model": fabricated_lwdetr_state(lwdetr_tiny_shapes), "args": args, "epoch": 59}, path)
    return path


def test_import_takes_over_every_shape_compatible_tensor(lwdetr_file, lwdetr_tiny_shapes, capsys):
    source = fabricated_lwdetr_state(lwdetr_tiny_shapes)
    torch.manual_seed(0)
    model = build_model(tiny())  # 21 classes, 13 groups
    fresh = {k: v.clone() for k, v in model.state_dict().items()}
    report = import_checkpoint(lwdetr_file, model)
    print(report.summary())
    state = model.state_dict()
    class_keys = [k for k in source if CLASS_HEAD_KEY.match(k)]
    assert len(class_keys) == 28
    for key, value in source.items():
        if key in class_keys:
            assert torch.equal(state[key], fresh[key]), key  # re-initialised: 91 -> 21 classes
        else:
            assert torch.equal(state[key], value), key
    pose_keys = [k for k in state if k.startswith("pose_heads.")]
    assert all(torch.equal(state[k], fresh[k]) for k in pose_keys)
    assert (len(report.loaded), len(report.reinitialised), len(report.dropped)) == (
        353,
        28 + len(pose_keys),
        0,
    )
    assert "loaded 353" in capsys.readouterr().out


def test_import_into_one_group_slices_queries_and_drops_group_heads(lwdetr_file, lwdetr_tiny_shapes):
    source = fabricated_lwdetr_state(lwdetr_tiny_shapes)
    model = build_model(tiny(group_detr=1))
    report = import_checkpoint(lwdetr_file, model)
    state = model.state_dict()
    assert torch.equal(state["query_feat.weight"], source["query_feat.weight"][:100])
    assert torch.equal(state["refpoint_embed.weight"], source["refpoint_embed.weight"][:100])
    assert torch.equal(state["transformer.enc_output.0.weight"], source["transformer.enc_output.0.weight"])
    assert len(report.dropped) == 12 * 12  # enc_output, _norm, class and bbox heads of groups 1..12
    assert sorted(report.sliced) == ["query_feat.weight", "refpoint_embed.weight"]


def test_import_with_id_map_remaps_class_rows(lwdetr_file, lwdetr_tiny_shapes):
    source = fabricated_lwdetr_state(lwdetr_tiny_shapes)
    id_map = [1, 2, 3, 44, -1] + list(range(50, 66))  # 21 entries; -1 keeps the fresh row
    torch.manual_seed(0)
    model = build_model(tiny())
    fresh_row = model.class_embed.weight[4].detach().clone()
    import_checkpoint(lwdetr_file, model, id_map)
    for key in ("class_embed.weight", "transformer.enc_out_class_embed.5.bias"):
        ours = model.state_dict()[key]
        for row, source_row in enumerate(id_map):
            if source_row >= 0:
                assert torch.equal(ours[row], source[key][source_row])
    assert torch.equal(model.class_embed.weight[4], fresh_row)


def test_import_caev2_encoder_only(tmp_path, lwdetr_tiny_shapes):
    source = fabricated_lwdetr_state(lwdetr_tiny_shapes)
    encoder = {"encoder." + k[len("backbone.0.encoder.") :]: v for k, v in source.items() if ".encoder." in k}
    extra = {"encoder.cls_token": torch.zeros(1, 1, 192), "encoder.norm.weight": torch.ones(192)}
    path = tmp_path / "caev2_tiny_300e_objects365.pth"
    torch.save({"model": {**encoder, **extra, "regressor.weight": torch.zeros(3)}}, path)
    model = build_model(tiny())
    report = import_checkpoint(path, model)
    state = model.state_dict()
    for key, value in encoder.items():
        assert torch.equal(state["backbone.0.encoder." + key[len("encoder.") :]], value)
    assert report.source_kind == "caev2"
    assert len(report.loaded) == len(encoder) == 93  # pos_embed, patch_embed (2), 6 blocks x 15
    assert len(report.dropped) == 3


def test_save_load_roundtrip_is_weights_only(tmp_path):
    torch.manual_seed(0)
    config = tiny(group_detr=2)
    model = build_model(config).eval()
    path = save_checkpoint(tmp_path / "ckpt.pt", model, config, metadata={"model_version": "test-1"})
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == "tinydetr-pose" and raw["format_version"] == 1
    assert raw["class_names"] == list(config.class_names)
    loaded, checkpoint = load_model(path)
    assert checkpoint.config == config and checkpoint.metadata["model_version"] == "test-1"
    for key, value in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value)


def test_bad_checkpoints_raise_checkpoint_error(tmp_path, lwdetr_file):
    with pytest.raises(CheckpointError, match="no such file"):
        read_checkpoint(tmp_path / "missing.pt")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="garbage.pt"):
        read_checkpoint(garbage)
    with pytest.raises(CheckpointError, match="import-lwdetr"):
        read_checkpoint(lwdetr_file)  # an LW-DETR file needs import-lwdetr
    with pytest.raises(CheckpointError, match="neither"):
        torch.save({"model": {"foo.weight": torch.zeros(1)}}, tmp_path / "foreign.pt")
        import_checkpoint(tmp_path / "foreign.pt", build_model(tiny(group_detr=1)))


def test_import_lwdetr_command(tmp_path, lwdetr_file, lwdetr_tiny_shapes, capsys):
    classes = tmp_path / "classes.txt"
    classes.write_text("# three objects\nmug\nbowl\ndrill\n")
    id_map = tmp_path / "map.json"
    id_map.write_text(json.dumps([47, 51, -1]))
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(dest="command"))
    output = tmp_path / "imported.pt"
    args = parser.parse_args(
        [
            "import-lwdetr",
            str(lwdetr_file),
            "--output",
            str(output),
            "--classes",
            str(classes),
            "--id-map",
            str(id_map),
        ]
    )
    assert args.run(args) == 0
    out = capsys.readouterr().out
    assert "loaded 381" in out and "28 class-remapped" in out and "dropped 0" in out
    model, checkpoint = load_model(output)
    assert checkpoint.class_names == ("mug", "bowl", "drill")
    source = fabricated_lwdetr_state(lwdetr_tiny_shapes)
    assert torch.equal(model.class_embed.weight[1], source["class_embed.weight"][51])


def test_inference_checkpoint_keeps_group_zero_in_float16_and_predicts_the_same(tmp_path):
    import torch

    from model.checkpoint import inference_checkpoint, load_model, read_checkpoint, save_checkpoint
    from model.config import tiny
    from model.tinydetr_pose import build_model

    torch.manual_seed(0)
    config = tiny(group_detr=3)
    model = build_model(config).eval()
    save_checkpoint(tmp_path / "train.pt", model, config, {"obj_ids": list(range(1, 22))})
    trained = read_checkpoint(tmp_path / "train.pt")
    for half in (False, True):
        torch.save(inference_checkpoint(trained, half=half), tmp_path / f"slim{half}.pt")
    exact, checkpoint = load_model(tmp_path / "slimFalse.pt")
    rounded, _ = load_model(tmp_path / "slimTrue.pt")
    slim = torch.load(tmp_path / "slimTrue.pt", weights_only=True)
    assert checkpoint.config.group_detr == 1 and checkpoint.metadata["obj_ids"][0] == 1
    assert slim["model"]["query_feat.weight"].shape == (100, 256)
    assert slim["model"]["query_feat.weight"].dtype == torch.float16
    assert not any(k.startswith("transformer.enc_output.1.") for k in slim["model"])
    # Group 0 alone is what eval mode runs anyway: the slim float32 checkpoint predicts exactly the same.
    images = torch.randn(1, 3, 192, 256)
    K = torch.tensor([[[300.0, 0, 128], [0, 300.0, 96], [0, 0, 1]]])
    with torch.no_grad():
        torch.testing.assert_close(exact(images, K)["pred_boxes"], model(images, K)["pred_boxes"])
    # float16 storage only rounds the weights.
    for name, value in rounded.state_dict().items():
        if value.is_floating_point():
            torch.testing.assert_close(value, exact.state_dict()[name], rtol=1e-3, atol=1e-4)


def test_average_mixes_two_checkpoints_and_keeps_the_tuned_metadata(tmp_path, capsys):
    torch.manual_seed(0)
    config = tiny(group_detr=1)
    start, tuned = build_model(config).eval(), build_model(config).eval()
    save_checkpoint(tmp_path / "start.pt", start, config, {"step": 0})
    save_checkpoint(tmp_path / "tuned.pt", tuned, config, {"step": 7, "obj_ids": list(range(1, 22))})
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers())
    paths = [str(tmp_path / name) for name in ("start.pt", "tuned.pt", "avg.pt")]
    args = parser.parse_args(["average", paths[0], paths[1], "--output", paths[2], "--fraction", "0.25"])
    assert args.run(args) == 0
    averaged, checkpoint = load_model(tmp_path / "avg.pt")
    assert checkpoint.metadata["step"] == 7 and checkpoint.metadata["obj_ids"][0] == 1
    assert checkpoint.metadata["averaged"]["fraction"] == 0.25
    key = "class_embed.weight"
    expected = 0.75 * start.state_dict()[key] + 0.25 * tuned.state_dict()[key]
    torch.testing.assert_close(averaged.state_dict()[key], expected, rtol=1e-3, atol=1e-3)  # float16 storage


def test_average_refuses_checkpoints_of_different_networks(tmp_path):
    from model.checkpoint import average_checkpoints

    save_checkpoint(tmp_path / "a.pt", build_model(tiny(group_detr=1)), tiny(group_detr=1))
    save_checkpoint(tmp_path / "b.pt", build_model(tiny(group_detr=2)), tiny(group_detr=2))
    a, b = read_checkpoint(tmp_path / "a.pt"), read_checkpoint(tmp_path / "b.pt")
    with pytest.raises(CheckpointError, match="different model configs"):
        average_checkpoints(a, b)
    with pytest.raises(ConfigError, match="fraction"):
        average_checkpoints(a, a, fraction=1.5)
