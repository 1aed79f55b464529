import numpy as np
import pytest

from poleimage.sim.geometry import beam, box, concat, cylinder


def test_box_volume_and_extent() -> None:
    m = box((2.0, 3.0, 4.0), (1.0, 1.0, 0.5), label=50)
    assert m.volume() == pytest.approx(24.0)
    np.testing.assert_allclose(m.vertices.min(axis=0), [0.0, -0.5, 0.5])
    np.testing.assert_allclose(m.vertices.max(axis=0), [2.0, 2.5, 4.5])
    assert set(m.labels.tolist()) == {50}


def test_cylinder_volume_is_that_of_its_polygon_prism() -> None:
    n, r, h = 12, 0.5, 3.0
    m = cylinder(r, h, (0.0, 0.0, 0.0), label=80, resolution=n)
    assert m.volume() == pytest.approx(0.5 * n * r**2 * np.sin(2 * np.pi / n) * h, rel=1e-9)
    assert m.vertices[:, 2].min() == pytest.approx(0.0) and m.vertices[:, 2].max() == pytest.approx(h)


def test_tapered_cylinder_narrows_at_top() -> None:
    m = cylinder(0.2, 5.0, (0.0, 0.0, 0.0), label=80, top_radius=0.1)
    top = m.vertices[m.vertices[:, 2] > 4.9]
    assert np.hypot(top[:, 0], top[:, 1]).max() == pytest.approx(0.1)


def test_beam_spans_its_end_points() -> None:
    m = beam((0.0, 0.0, 1.0), (3.0, 4.0, 1.0), 0.1, label=80)
    assert m.volume() == pytest.approx(0.1 * 0.1 * 5.0)
    centre = m.vertices.mean(axis=0)
    np.testing.assert_allclose(centre, [1.5, 2.0, 1.0], atol=1e-9)


def test_concat_rebases_indices() -> None:
    a = box((1.0, 1.0, 1.0), (0.0, 0.0, 0.0), 1)
    b = box((1.0, 1.0, 1.0), (5.0, 0.0, 0.0), 2)
    m = concat([a, b])
    assert m.n_triangles == 24 and m.triangles.max() == 15
    assert m.volume() == pytest.approx(2.0)
