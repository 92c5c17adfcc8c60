"""Symmetry transformations of an object model, as the BOP toolkit derives them from `models_info.json`.

The set is what MSSD and MSPD minimise over, so it must match bop_toolkit's
`misc.get_symmetry_transformations` element for element (the order does not change the metrics, but we keep
it: discrete entries outer, continuous angles inner, the identity first).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from model.rotations import axis_angle_matrix


def symmetry_transformations(model_info: dict[str, Any], max_sym_disc_step: float = 0.01) -> list[dict]:
    """All symmetry transformations {"R": (3, 3), "t": (3, 1) mm} of one object.

    `max_sym_disc_step` is the largest step, as a fraction of the object's diameter, that the vertex furthest
    from a continuous-symmetry axis travels between two sampled rotations; BOP19 uses 0.01, giving
    ceil(pi / 0.01) = 315 rotations per continuous symmetry. A continuous symmetry rotates about the axis
    through the point `offset` (mm), so its translation is offset - R offset.
    """
    discrete = [{"R": np.eye(3), "t": np.zeros((3, 1))}]
    for flat in model_info.get("symmetries_discrete", []):
        matrix = np.asarray(flat, dtype=np.float64).reshape(4, 4)
        discrete.append({"R": matrix[:3, :3], "t": matrix[:3, 3].reshape(3, 1)})

    continuous = []
    for symmetry in model_info.get("symmetries_continuous", []):
        axis = np.asarray(symmetry["axis"], dtype=np.float64)
        offset = np.asarray(symmetry["offset"], dtype=np.float64).reshape(3, 1)
        steps = int(math.ceil(math.pi / max_sym_disc_step))
        step_angle = 2.0 * math.pi / steps
        for index in range(steps):
            R = axis_angle_matrix(axis, index * step_angle)
            continuous.append({"R": R, "t": -R @ offset + offset})

    if not continuous:
        return discrete
    return [
        {"R": cont["R"] @ disc["R"], "t": cont["R"] @ disc["t"] + cont["t"]}
        for disc in discrete
        for cont in continuous
    ]
