"""Typed configuration: the model presets, the one converter from plain data, the synthetic generator's
frozen settings."""

from __future__ import annotations

import dataclasses
import enum
import json
from dataclasses import dataclass, field
from typing import Literal

import pytest

from model import config as cfg
from model.errors import ConfigError
from model.typed_config import deep_merge, from_mapping, to_mapping


def test_tiny_is_the_default_and_matches_lwdetr_tiny():
    tiny = cfg.tiny()
    assert tiny == cfg.ModelConfig()
    assert (tiny.encoder.embed_dim, tiny.encoder.depth, tiny.encoder.num_heads) == (192, 6, 12)
    assert tiny.encoder.window_block_indexes == (0, 2, 4)
    assert tiny.encoder.out_feature_indexes == (1, 3, 5)
    assert (tiny.decoder.num_layers, tiny.decoder.cross_attn_heads, tiny.decoder.num_points) == (3, 16, 2)
    assert (tiny.num_queries, tiny.group_detr, tiny.num_classes) == (100, 13, 21)


def test_small_preset_differs_where_lwdetr_small_does():
    small = cfg.preset("small")
    assert small.encoder.depth == 10 and small.num_queries == 300
    assert small.encoder.out_feature_indexes == (2, 4, 5, 9)


def test_round_trip_through_json_is_exact():
    original = cfg.tiny(input_height=512, pose={"allocentric": False})
    assert cfg.ModelConfig.from_json(original.to_json()) == original
    assert original.pose.allocentric is False and original.pose.canonical_focal == 1000.0


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"input_height": 500}, "multiple of 64"),
        ({"num_classes": 3}, "class_names"),
        ({"no_such_key": 1}, r"unknown ModelConfig key\(s\): no_such_key"),
        ({"encoder": {"depht": 6}}, r"unknown EncoderConfig key\(s\): encoder.depht"),
        ({"encoder": {"depth": "six"}}, "encoder.depth: 'six' is not a valid int"),
        ({"pose": {"allocentric": 1}}, "pose.allocentric: 1 is not a valid bool"),
        ({"image_mean": [0.5, 0.5]}, "image_mean: expected 3 values, got 2"),
    ],
)
def test_invalid_configs_name_the_problem(changes, message):
    with pytest.raises(ConfigError, match=message):
        cfg.tiny(**changes)


def test_unknown_preset_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown model preset"):
        cfg.preset("huge")


class Colour(enum.Enum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Inner:
    enabled: bool = True
    size: tuple[int, int] = (1, 2)
    names: tuple[str, ...] = ()


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    folder: str | None = None
    mode: Literal["fast", "exact"] = "fast"
    colour: Colour = Colour.RED
    rate: float = 0.5

    def __post_init__(self) -> None:
        if self.rate <= 0:
            raise ConfigError(f"rate must be > 0, got {self.rate}")


def test_the_converter_reads_every_kind_of_field_and_writes_plain_data():
    data = {"inner": {"size": [3, 4], "names": "one"}, "folder": None, "mode": "exact", "colour": "blue",
            "rate": "1e-4"}  # fmt: skip
    built = from_mapping(Outer, data)
    assert built == Outer(Inner(size=(3, 4), names=("one",)), None, "exact", Colour.BLUE, 1e-4)
    plain = to_mapping(built)
    assert plain == {"inner": {"enabled": True, "size": [3, 4], "names": ["one"]}, "folder": None,
                     "mode": "exact", "colour": "blue", "rate": 1e-4}  # fmt: skip
    assert from_mapping(Outer, json.loads(json.dumps(plain))) == built
    assert from_mapping(Outer, {"inner": False}).inner == Inner(enabled=False)  # a switched section
    assert from_mapping(Outer, {"inner": Inner(size=(5, 6))}).inner.size == (5, 6)  # objects stay


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"inner": {"sise": [1, 2]}}, r"unknown Inner key\(s\): outer.inner.sise"),
        ({"inner": {"size": [1, 2, 3]}}, "outer.inner.size: expected 2 values, got 3"),
        ({"inner": [1]}, "outer.inner: expected a mapping, got list"),
        ({"mode": "slow"}, "outer.mode: 'slow' is not one of 'fast', 'exact'"),
        ({"colour": "green"}, "outer.colour: 'green' is not one of 'red', 'blue'"),
        ({"folder": ["a"]}, r"outer.folder: \['a'\] is not a valid str"),
        ({"rate": True}, "outer.rate: True is not a valid float"),
        ({"rate": 0}, "outer: rate must be > 0, got 0"),  # the __post_init__ check, placed in the tree
    ],
)
def test_the_converter_names_the_key_path_of_bad_input(data, message):
    with pytest.raises(ConfigError, match=message):
        from_mapping(Outer, data, path="outer")


def test_deep_merge_and_custom_builders():
    assert deep_merge({"a": {"b": 1, "c": 2}, "d": 3}, {"a": {"c": 4}}) == {"a": {"b": 1, "c": 4}, "d": 3}
    built = from_mapping(Outer, {"inner": "small"}, builders={Inner: lambda value, path: Inner(size=(0, 0))})
    assert built.inner.size == (0, 0)


def test_checkpoint_and_onnx_configs_read_back_exactly():
    """What checkpoints (`config`) and the ONNX metadata (`tinypose.config`) store: to_dict / to_json."""
    small = cfg.preset("small", input_width=320, class_names=tuple("abc"), num_classes=3)
    assert cfg.ModelConfig.from_dict(small.to_dict()) == small
    assert cfg.ModelConfig.from_json(small.to_json()) == small
    assert json.loads(small.to_json())["encoder"]["window_block_indexes"] == [0, 1, 3, 6, 7, 9]


def test_synthesis_settings_are_frozen_checked_and_read_back():
    from training.synthesis.config import YCBV_CAMERA, CameraConfig, SceneConfig, SynthConfig, preset

    config = preset("ci")
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.seed = 3  # type: ignore[misc]
    changed = dataclasses.replace(config, scene=dataclasses.replace(config.scene, min_objects=3))
    assert changed.scene.min_objects == 3 and config.scene.min_objects == 2
    # a dataset's synth_config.json holds to_dict(); it reads back to the same settings
    stored = json.loads(json.dumps({"config": changed.to_dict()}))["config"]
    assert from_mapping(SynthConfig, stored) == changed
    with pytest.raises(ConfigError, match="objects-per-image"):
        SceneConfig(min_objects=4, max_objects=2)
    with pytest.raises(ConfigError, match="camera-jitter"):
        dataclasses.replace(config.camera, focal_jitter=1.0)
    with pytest.raises(ConfigError, match="--camera '1,1,0,0,4,4': camera focal lengths"):
        CameraConfig.parse("1,1,0,0,4,4")
    # a list of cameras names YCB-V's own like any other
    ycbv = CameraConfig.parse("ycbv")
    assert (ycbv.fx, ycbv.fy, ycbv.cx, ycbv.cy, ycbv.width, ycbv.height) == YCBV_CAMERA
    assert CameraConfig.parse("760,760,320,240,640,480").fx == 760.0
    with pytest.raises(ConfigError, match="--workers must be >= 1"):
        dataclasses.replace(config, workers=0)
    with pytest.raises(ConfigError, match="post: post.jpeg_quality_range"):
        from_mapping(SynthConfig, {"post": {"jpeg_quality_range": [90, 10]}})
