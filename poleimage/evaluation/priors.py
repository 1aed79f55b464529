"""Pose priors as the evaluations and benchmarks make them from a data set's true poses: a robot's rough
idea of where it is (``noisy_pose``), and an upload's ``pose_prior`` JSON (``prior_json``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from poleimage.matching import pose_from_xyyaw, yaw_of

F64 = npt.NDArray[np.float64]
EXACT = {"sigma_xy_m": 0.05, "sigma_yaw_deg": 0.2}  # what an exact prior (a mapping run's pose) claims


def noisy_pose(pose: F64, sigma_xy_m: float, sigma_yaw_deg: float, rng: np.random.Generator) -> F64:
    """``pose`` moved by N(0, sigma_xy_m) in x and y and turned by N(0, sigma_yaw_deg)."""
    return pose_from_xyyaw(
        pose[0, 3] + rng.normal(0, sigma_xy_m),
        pose[1, 3] + rng.normal(0, sigma_xy_m),
        pose[2, 3],
        yaw_of(pose) + np.radians(rng.normal(0, sigma_yaw_deg)),
    )


def prior_json(
    pose: F64, sigma_xy_m: float, sigma_yaw_deg: float, rng: np.random.Generator
) -> dict[str, Any]:
    """The ``pose_prior`` of an upload: the exact pose as a matrix when both sigmas are 0, else x, y and yaw
    drawn around it with those uncertainties."""
    if sigma_xy_m == 0 and sigma_yaw_deg == 0:
        return {"matrix": pose.tolist(), **EXACT}
    return {
        "x": float(pose[0, 3] + rng.normal(0, sigma_xy_m)),
        "y": float(pose[1, 3] + rng.normal(0, sigma_xy_m)),
        "z": float(pose[2, 3]),
        "yaw_deg": math.degrees(yaw_of(pose)) + float(rng.normal(0, sigma_yaw_deg)),
        "sigma_xy_m": sigma_xy_m,
        "sigma_yaw_deg": sigma_yaw_deg,
    }
