"""Typed model configuration: presets, validation and serialisation."""

from __future__ import annotations

import pytest

from model import config as cfg
from model.errors import ConfigError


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
        ({"no_such_key": 1}, "unknown ModelConfig keys: no_such_key"),
        ({"encoder": {"depht": 6}}, "unknown EncoderConfig keys: depht"),
    ],
)
def test_invalid_configs_name_the_problem(changes, message):
    with pytest.raises(ConfigError, match=message):
        cfg.tiny(**changes)


def test_unknown_preset_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown model preset"):
        cfg.preset("huge")
