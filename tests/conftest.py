"""Shared fixtures: the test data in `tests/data/` and the reference files kept beside the repository.

`tests/data/` holds what this project compiled or generated itself (LW-DETR-tiny's state-dict key list, the
metric vectors made with bop_toolkit, the CRD schemas). Other projects' files (the textured YCB scans, the
real YCB-V frames, PoseCNN's keyframe list, a BOP19 result file from bop_toolkit's tests) stay in the `shared`
folder next to the clone (`shared/reference/` beside it, or the folder named by TINYPOSE_REFERENCE): tests
read them from there, never copy them, and skip with a one-line reason where it is absent.

Helper modules in this folder are imported as `tests.NAME` (the repository root is on pytest's path).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TEST_DATA = REPO / "tests" / "data"


def reference_root() -> Path:
    """Where the reference files are: $TINYPOSE_REFERENCE, else `shared/reference` beside the clone."""
    return Path(os.environ.get("TINYPOSE_REFERENCE", REPO.parent / "shared" / "reference"))


def _required(path: Path, what: str) -> Path:
    if not path.exists():
        pytest.skip(f"needs {what} at {path} (set TINYPOSE_REFERENCE to the reference folder)")
    return path


@pytest.fixture(scope="session")
def ycb_textured_models() -> Path:
    """The YCB textured scans, one folder per object (`025_mug/textured.obj` + .mtl + texture)."""
    return _required(reference_root() / "ycbv" / "textured_models", "the YCB textured scans")


@pytest.fixture(scope="session")
def real_ycbv_split() -> Path:
    """A BOP-layout dataset root with one real YCB-V test frame and its 6D ground truth (split `test`)."""
    return _required(reference_root() / "ycbv" / "real" / "ycbv_scene50", "the real YCB-V frame")


@pytest.fixture(scope="session")
def posecnn_keyframes() -> Path:
    """PoseCNN's list of the 2,949 YCB-V test keyframes (YCB_Video_toolbox's `keyframe.txt`)."""
    return _required(reference_root() / "ycbv" / "keyframe.txt", "PoseCNN's keyframe list")


@pytest.fixture(scope="session")
def bop19_result_csv() -> Path:
    """A real BOP19 result file for YCB-V (CNOS + FastSAM + MegaPose; bop_toolkit's test data)."""
    name = "cnos-fastsammegapose_ycbv-test_8fe0af14-16e3-431a-83e7-df00e93828a6.csv"
    return _required(reference_root() / "ycbv" / name, "bop_toolkit's sample result file")


def read_shape_list(path: Path) -> dict[str, tuple[int, ...]]:
    """A `key<TAB>(d0, d1, ...)` list, one tensor a line, as {key: shape} in file order."""
    shapes = {}
    for line in path.read_text().splitlines():
        key, shape = line.split("\t")
        shapes[key] = tuple(int(s) for s in shape.strip("()").split(",") if s.strip())
    return shapes


@pytest.fixture(scope="session")
def lwdetr_tiny_shapes() -> dict[str, tuple[int, ...]]:
    """The 381 keys and shapes of the official LW-DETR-tiny (COCO) state dict, in its order."""
    return read_shape_list(TEST_DATA / "lwdetr_tiny_state_dict.txt")
