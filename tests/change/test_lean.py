"""A pole's lean from the returns on its shaft (``poleimage.change.lean``): upright, tilted, a sign's plate,
too little seen."""

from __future__ import annotations

import math

import numpy as np
import pytest

from poleimage.change.lean import (
    LeanConfig,
    lean_change_deg,
    lean_deg,
    pass_lean,
    rotate_lean,
    shaft_lean,
)
from poleimage.errors import PoleImageError


def _shaft(lean_deg_: float, toward_deg: float, radius: float = 0.1, seed: int = 0) -> np.ndarray:
    """Returns on the near side of a round shaft from 0 to 4 m, leaning ``lean_deg_`` toward a bearing."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.0, 4.0, 400)
    a = rng.uniform(-math.pi / 3, math.pi / 3, 400)  # the side the sensor sees
    t = math.tan(math.radians(lean_deg_))
    axis = np.c_[z * t * math.cos(math.radians(toward_deg)), z * t * math.sin(math.radians(toward_deg))]
    surface = axis + radius * np.c_[np.cos(a), np.sin(a)]
    out: np.ndarray = np.c_[surface + rng.normal(0, 0.01, (400, 2)), z]
    return out


@pytest.mark.parametrize(("tilt", "toward"), [(0.0, 0.0), (5.0, 30.0), (10.0, 200.0)])
def test_the_lean_of_a_shaft_is_read_to_half_a_degree(tilt: float, toward: float) -> None:
    lean = shaft_lean(_shaft(tilt, toward), 0.1)
    assert lean is not None and lean_deg(lean) == pytest.approx(tilt, abs=0.5)
    if tilt:
        assert math.degrees(math.atan2(lean[1], lean[0])) % 360 == pytest.approx(toward, abs=5.0)


def test_a_sign_plate_beside_the_shaft_does_not_tilt_it() -> None:
    rng = np.random.default_rng(1)
    plate = np.c_[rng.uniform(-0.3, 0.3, 150), np.full(150, 0.12), rng.uniform(2.2, 2.8, 150)]
    pts = np.vstack([_shaft(0.0, 0.0), plate])
    untrimmed = shaft_lean(pts, 0.1, LeanConfig(trim_m=10.0))
    lean = shaft_lean(pts, 0.1)
    assert untrimmed is not None and lean is not None
    assert lean_deg(lean) < 1.0 < lean_deg(untrimmed)


def test_too_little_of_the_shaft_gives_no_lean() -> None:
    pts = _shaft(0.0, 0.0)
    assert shaft_lean(pts[pts[:, 2] < 1.5], 0.1) is None  # seen over 1 m of height only
    assert shaft_lean(pts[:10], 0.1) is None
    assert pass_lean([None, None]) is None


def test_a_pass_and_the_change_between_two_leans() -> None:
    # the median: one scan's stray fit (0.9) does not move the pass
    assert pass_lean([(0.0, 0.1), None, (0.0, 0.9), (0.0, 0.2)]) == pytest.approx((0.0, 0.2))
    up, tilted = (0.0, 0.0), (math.tan(math.radians(7.0)), 0.0)
    assert lean_change_deg(up, tilted) == pytest.approx(7.0)
    assert lean_change_deg(tilted, tilted) == pytest.approx(0.0, abs=1e-6)


def test_a_lean_rotated_into_the_world_keeps_its_angle_and_turns_with_the_heading() -> None:
    from scipy.spatial.transform import Rotation

    lean = (math.tan(math.radians(6.0)), 0.0)  # 6 degrees toward the sensor's x axis
    heading = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    world = rotate_lean(lean, heading)
    assert world == pytest.approx((0.0, lean[0]), abs=1e-12)  # toward the world's y axis
    assert rotate_lean(lean, np.eye(3)) == pytest.approx(lean, abs=1e-12)
    # a sensor pitched 2 degrees about its y axis sees a shaft 2 degrees off what it is
    pitched = Rotation.from_euler("y", 2, degrees=True).as_matrix()
    assert lean_deg(rotate_lean((0.0, 0.0), pitched)) == pytest.approx(2.0, abs=1e-9)
    with pytest.raises(PoleImageError, match="past the horizontal"):
        rotate_lean(lean, Rotation.from_euler("x", 180, degrees=True).as_matrix())
