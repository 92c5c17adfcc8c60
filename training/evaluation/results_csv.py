"""BOP result files: `scene_id,im_id,obj_id,score,R,t,time`, R row-major, t in mm, time in s per image.

Named `METHOD_DATASET-SPLIT[-SPLITTYPE][_ID].csv` (bop_toolkit's `parse_result_filename`), so METHOD may not
contain `_`. Inside the code poses are metres; this module converts at the boundary.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.errors import DatasetError

HEADER = "scene_id,im_id,obj_id,score,R,t,time"
MM_PER_M = 1000.0
_METHOD_PATTERN = re.compile(r"^[A-Za-z0-9.+]+(-[A-Za-z0-9.+]+)*$")


@dataclass(frozen=True)
class Prediction:
    """One pose estimate: R model->camera (3, 3), t_m (3,) metres, `time_s` seconds per image (-1 unknown)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t_m: np.ndarray
    time_s: float = -1.0


@dataclass(frozen=True)
class ResultName:
    method: str
    dataset: str
    split: str
    split_type: str | None = None


def result_filename(method: str, dataset: str, split: str, split_type: str | None = None) -> str:
    """`METHOD_DATASET-SPLIT[-SPLITTYPE].csv`; rejects a method name bop_toolkit could not parse back."""
    if not method or "_" in method or not _METHOD_PATTERN.match(method):
        raise ValueError(f"method name {method!r} must be non-empty, without '_' (e.g. 'tinydetrpose')")
    for name, value in (("dataset", dataset), ("split", split)):
        if not value or "_" in value or "-" in value:
            raise ValueError(f"{name} {value!r} must be non-empty, without '_' or '-'")
    return f"{method}_{dataset}-{split}" + (f"-{split_type}" if split_type else "") + ".csv"


def parse_result_filename(path: str | Path) -> ResultName:
    """The method, dataset and split encoded in a result file name."""
    stem = Path(path).name
    if not stem.endswith(".csv"):
        raise DatasetError(path, "a BOP result file name ends with .csv")
    parts = stem[: -len(".csv")].split("_")
    if len(parts) < 2 or not parts[0]:
        raise DatasetError(path, "expected the name METHOD_DATASET-SPLIT[-SPLITTYPE][_ID].csv")
    info = parts[1].split("-")
    if len(info) < 2 or not all(info[:2]):
        raise DatasetError(path, "expected the name METHOD_DATASET-SPLIT[-SPLITTYPE][_ID].csv")
    return ResultName(parts[0], info[0], info[1], info[2] if len(info) > 2 else None)


def _format_number(value: float) -> str:
    return repr(float(value))


def format_line(prediction: Prediction) -> str:
    """One CSV line of a prediction (t converted to mm)."""
    R = " ".join(_format_number(v) for v in np.asarray(prediction.R, dtype=np.float64).reshape(9))
    t = " ".join(
        _format_number(v * MM_PER_M) for v in np.asarray(prediction.t_m, dtype=np.float64).reshape(3)
    )
    return (
        f"{int(prediction.scene_id)},{int(prediction.im_id)},{int(prediction.obj_id)},"
        f"{_format_number(prediction.score)},{R},{t},{_format_number(prediction.time_s)}"
    )


def write_results(path: str | Path, predictions: Iterable[Prediction]) -> Path:
    """Write a BOP result CSV (with header). The time of each image must be the same on all its lines."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [HEADER] + [format_line(p) for p in predictions]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _parse_floats(text: str, count: int, path: Path, line_number: int, name: str) -> np.ndarray:
    pieces = text.split()
    if len(pieces) != count:
        raise DatasetError(path, f"{name} needs {count} numbers separated by spaces, got {len(pieces)}",
                           f"line {line_number}")  # fmt: skip
    try:
        values = np.array([float(p) for p in pieces], dtype=np.float64)
    except ValueError:
        raise DatasetError(path, f"{name} is not numeric: {text!r}", f"line {line_number}") from None
    if not np.all(np.isfinite(values)):
        raise DatasetError(path, f"{name} contains NaN or inf", f"line {line_number}")
    return values


def parse_line(line: str, path: Path, line_number: int) -> Prediction:
    fields = line.split(",")
    if len(fields) != 7:
        raise DatasetError(
            path, f"expected 7 comma-separated fields ({HEADER}), got {len(fields)}", f"line {line_number}"
        )
    try:
        scene_id, im_id, obj_id = (int(f) for f in fields[:3])
    except ValueError:
        raise DatasetError(
            path, "scene_id, im_id and obj_id must be integers", f"line {line_number}"
        ) from None
    try:
        score, time_s = float(fields[3]), float(fields[6])
    except ValueError:
        raise DatasetError(path, "score and time must be numbers", f"line {line_number}") from None
    if not math.isfinite(score) or not math.isfinite(time_s):
        raise DatasetError(path, "score and time must be finite", f"line {line_number}")
    R = _parse_floats(fields[4], 9, path, line_number, "R").reshape(3, 3)
    t_mm = _parse_floats(fields[5], 3, path, line_number, "t")
    return Prediction(scene_id, im_id, obj_id, score, R, t_mm / MM_PER_M, time_s)


def read_results(path: str | Path, check_timings: bool = True) -> list[Prediction]:
    """Read a BOP result CSV. Malformed lines raise DatasetError naming the file and the line.

    With `check_timings`, every line of one image must carry the same time (within 1 ms), as bop_toolkit
    requires.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "result file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(path, f"cannot read: {err}") from None
    predictions = []
    for line_number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or (line_number == 1 and line.replace(" ", "") == HEADER):
            continue
        predictions.append(parse_line(line, path, line_number))
    if check_timings:
        check_consistent_timings(predictions, path)
    return predictions


def check_consistent_timings(predictions: Iterable[Prediction], path: str | Path) -> None:
    times: dict[tuple[int, int], float] = {}
    for p in predictions:
        key = (p.scene_id, p.im_id)
        if key in times and abs(times[key] - p.time_s) > 0.001:
            raise DatasetError(
                path, f"image (scene {key[0]}, im {key[1]}) has different times {times[key]} and {p.time_s}"
            )
        times.setdefault(key, p.time_s)
