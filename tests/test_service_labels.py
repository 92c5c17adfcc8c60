"""One answer per detected object by default: the engine's top-k over (query, class) pairs may list one
query under several labels, and `all_labels` is the opt-in to see them all."""

from __future__ import annotations

import numpy as np
import pytest

from model.onnx_contract import EngineMetadata
from service.engine import EngineOutputs
from service.errors import RequestError
from service.inputs import parse_options
from service.preprocessing import prepare_frame
from service.response import best_label_per_query, build_detections

CLASS_NAMES = ("box", "can", "mug")
K = np.array([[500.0, 0, 160], [0, 500.0, 128], [0, 0, 1]])
META = EngineMetadata("labels", "1", CLASS_NAMES, (256, 320), (0.5,) * 3, (0.25,) * 3, 5, (0, 0, 0), {})


def _outputs() -> EngineOutputs:
    """Five top-k entries from three queries: query A under labels 1 and 2, query B under 0 and 2, C once."""
    box_a, box_b, box_c = [10, 10, 50, 60], [100, 40, 160, 90], [200, 100, 240, 180]
    t_a, t_b, t_c = [0.0, 0.0, 0.8], [0.1, 0.0, 1.0], [0.2, 0.1, 1.2]
    scores = np.array([[0.9, 0.7, 0.6, 0.55, 0.3]], np.float32)
    labels = np.array([[1, 0, 2, 2, 1]], np.int64)
    boxes = np.array([[box_a, box_b, box_a, box_b, box_c]], np.float32)
    translations = np.array([[t_a, t_b, t_a, t_b, t_c]], np.float32)
    rotations = np.broadcast_to(np.eye(3, dtype=np.float32), (1, 5, 3, 3)).copy()
    return EngineOutputs(scores, labels, boxes, rotations, translations)


def _detections(**options: object) -> list:
    frame = prepare_frame(np.zeros((256, 320, 3), np.uint8), K, (256, 320), (0.5,) * 3, (0.25,) * 3)
    parsed = parse_options(
        options.get("score_threshold", "0"), None, options.get("classes"), CLASS_NAMES,
        options.get("all_labels"),
    )  # fmt: skip
    return build_detections(_outputs(), frame, K, (256, 320), parsed, META)


def test_best_label_per_query_keeps_the_first_entry_of_each_query() -> None:
    out = _outputs()
    mask = best_label_per_query(out.boxes[0], out.translations[0], out.scores[0])
    assert mask.tolist() == [True, True, False, False, True]


def test_each_object_is_answered_once_under_its_best_class_by_default() -> None:
    assert [(d.label, round(d.score, 2)) for d in _detections()] == [("can", 0.9), ("box", 0.7), ("can", 0.3)]


def test_all_labels_lists_every_pair_above_the_threshold() -> None:
    labels = [d.label for d in _detections(all_labels="true")]
    assert labels == ["can", "box", "mug", "mug", "can"]
    assert len(_detections(all_labels=True, score_threshold="0.58")) == 3


def test_a_class_filter_does_not_promote_an_objects_second_label() -> None:
    # Queries A and B are best explained as can / box; asking for mugs finds none of them.
    assert _detections(classes="mug") == []
    assert [d.score for d in _detections(classes="mug", all_labels="true")] == pytest.approx([0.6, 0.55])


@pytest.mark.parametrize("value", ["maybe", "2", "[]"])
def test_a_bad_all_labels_value_is_a_422_naming_it(value: str) -> None:
    with pytest.raises(RequestError) as err:
        parse_options(None, None, None, CLASS_NAMES, value)
    assert err.value.status == 422 and err.value.field == "all_labels"
