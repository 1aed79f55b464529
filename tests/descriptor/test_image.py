"""Pole-Images of points placed by hand."""

import numpy as np
import pytest

from poleimage.descriptor.image import PoleImageConfig, local_points, pole_image
from poleimage.detection import Pole
from poleimage.errors import PoleImageError

POLE = Pole(x=10.0, y=-2.0, z=-1.7, height=3.0, radius=0.1, score=1.0, points=50)


def _at(bearing_deg: float, r: float, h: float) -> list[float]:
    """A point at bearing (degrees) and distance r from POLE's axis, h metres above its base."""
    a = np.radians(bearing_deg)
    return [POLE.x + r * np.cos(a), POLE.y + r * np.sin(a), POLE.z + h, 0.5]


def test_points_fall_in_the_cells_of_their_bearing_and_height() -> None:
    pts = np.array([_at(0.5, 1.0, 0.225), _at(90.5, 2.5, 1.0), _at(359.5, 0.5, 4.19)], np.float32)
    img = pole_image(pts, POLE)
    assert img.shape == (80, 360) and img.dtype == np.uint8
    # rows of 5 cm from 0.2 m above the base: 0.225 -> row 0, 1.0 -> row 16, 4.19 -> row 79
    assert sorted(zip(*np.nonzero(img), strict=True)) == [(0, 0), (16, 90), (79, 359)]


def test_own_returns_far_returns_and_ground_are_left_out() -> None:
    pts = np.array(
        [
            _at(45.0, 0.2, 1.0),  # on the shaft (radius 0.1 + margin 0.15)
            _at(45.0, 3.1, 1.0),  # beyond 3 m
            _at(45.0, 1.0, 0.1),  # ground: below 0.2 m
            _at(45.0, 1.0, 4.3),  # above the top band
            _at(45.0, 1.0, 1.0),  # kept
        ],
        np.float32,
    )
    assert len(local_points(pts, POLE)) == 1
    assert int(pole_image(pts, POLE).sum()) == 1


def test_config_sets_the_grid() -> None:
    cfg = PoleImageConfig(rows=10, cols=36, min_height_m=0.0, max_height_m=1.0, radius_m=2.0)
    img = pole_image(np.array([_at(15.0, 1.5, 0.55)], np.float32), POLE, cfg)
    assert img.shape == (10, 36)
    assert list(zip(*np.nonzero(img), strict=True)) == [(5, 1)]


def test_turning_the_sensor_rolls_the_image() -> None:
    rng = np.random.default_rng(0)
    pts = np.array([_at(b, r, h) for b, r, h in rng.uniform([0, 0.5, 0.3], [360, 2.9, 3.0], (200, 3))])
    yaw = np.radians(30.0)
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    turned = pts.copy()
    turned[:, :2] = pts[:, :2] @ rot.T
    x, y = rot @ [POLE.x, POLE.y]
    pole_turned = Pole(float(x), float(y), POLE.z, POLE.height, POLE.radius, POLE.score, POLE.points)
    a, b = pole_image(pts, POLE), pole_image(turned, pole_turned)
    # bearings near a column edge may round either way: compare after the 30-column roll
    assert np.mean(np.roll(a, 30, axis=1) == b) > 0.998


def test_bad_points_raise() -> None:
    with pytest.raises(PoleImageError):
        pole_image(np.zeros((5, 2), np.float32), POLE)


def test_images_of_a_whole_scan_equal_the_images_one_by_one() -> None:
    from poleimage.descriptor.image import pole_images

    rng = np.random.default_rng(2)
    pts = np.concatenate(
        [rng.uniform([-40, -40, -1.7, 0], [40, 40, 2.5, 1], (20000, 4)), np.array([_at(10.0, 1.0, 1.0)])]
    ).astype(np.float32)
    poles = [POLE, Pole(-39.0, 39.5, -1.7, 2.0, 0.1, 1.0, 9), Pole(100.0, 0.0, -1.7, 2.0, 0.1, 1.0, 9)]
    images = pole_images(pts, poles)
    assert images.shape == (3, 80, 360)
    for img, p in zip(images, poles, strict=True):
        assert np.array_equal(img, pole_image(pts, p))
    assert images[0].sum() > 0 and images[2].sum() == 0  # the third lies outside the scan
