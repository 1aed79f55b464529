import numpy as np
import pytest

from poleimage.detection.ground import GroundConfig, estimate_ground


def _grid(lo: float, hi: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    g = np.arange(lo, hi, step)
    x, y = np.meshgrid(g, g, indexing="ij")
    return x.ravel(), y.ravel()


def _points(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    return np.stack([x, y, z, np.zeros_like(x)], axis=1).astype(np.float32)


def test_sloped_ground_is_ground_and_a_box_on_it_is_not() -> None:
    x, y = _grid(-20, 20, 0.25)
    z = -1.73 + 0.05 * x  # a 5 % slope: 2 m of height change across the scene
    ground = _points(x, y, z)
    bx, by = _grid(4.1, 6.0, 0.1)  # a 2 x 2 m box, 1.5 m tall, standing at x = 4..6
    box_top = _points(bx, by, -1.73 + 0.05 * bx + 1.5)
    pts = np.concatenate([ground, box_top])
    model, mask = estimate_ground(pts)
    assert mask[: len(ground)].all()
    assert not mask[len(ground) :].any()
    np.testing.assert_allclose(model.height_at(np.array([0.5]), np.array([0.5])), [-1.73], atol=0.2)


def test_low_outlier_does_not_pull_the_ground_down() -> None:
    x, y = _grid(-10, 10, 0.25)
    ground = _points(x, y, np.full_like(x, -1.7))
    outlier = _points(np.array([2.1]), np.array([2.1]), np.array([-9.0]))
    curb_top = _points(np.array([2.3]), np.array([2.3]), np.array([-1.55]))
    model, mask = estimate_ground(np.concatenate([ground, outlier, curb_top]))
    assert mask[: len(ground)].all() and mask[-1]
    assert model.height_at(np.array([2.1]), np.array([2.1]))[0] > -2.0


def test_unseen_cells_have_no_ground() -> None:
    x, y = _grid(0, 4, 0.5)
    model, mask = estimate_ground(_points(x, y, np.full_like(x, -1.7)), GroundConfig(cell_m=1.0))
    assert mask.all()
    assert np.isnan(model.height_at(np.array([30.0]), np.array([30.0]))[0])


def test_a_crown_over_unseen_ground_is_no_ground() -> None:
    # a street seen all round a 7 x 7 m patch no ray reaches the ground of, under a crown 3.6 m up: the
    # patch's lowest returns are leaves, and a window of cells that sees nothing lower took them for ground
    x, y = _grid(-15, 15, 0.25)
    hole = (np.abs(x - 8.0) < 3.5) & (np.abs(y) < 3.5)
    street = _points(x[~hole], y[~hole], np.full((~hole).sum(), -1.73))
    cx, cy = _grid(-3.4, 3.5, 0.2)
    crown = _points(cx + 8.0, cy, np.full_like(cx, -1.73 + 3.6))
    model, mask = estimate_ground(np.concatenate([street, crown]))
    assert mask[: len(street)].all() and not mask[len(street) :].any()
    # at most the 0.2 m a metre the ground may rise, from the street 3.5 m away
    assert model.height_at(np.array([8.0]), np.array([0.0]))[0] < -1.73 + 0.2 * 3.5 + 0.01
    steep = estimate_ground(np.concatenate([street, crown]), GroundConfig(max_slope=10.0))[0]
    assert steep.height_at(np.array([8.0]), np.array([0.0]))[0] == pytest.approx(-1.73 + 3.6)
