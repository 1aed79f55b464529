"""The builders of vehicles and people: their labels and their size, worked out from the draws they make."""

import numpy as np
import pytest

from poleimage.sim import objects as ob
from poleimage.sim.geometry import Mesh


def _signed_volume(m: Mesh) -> float:
    v = m.vertices[m.triangles]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def _size(m: ob.Movable) -> tuple[float, float, float]:
    return (m.length, m.width, m.height)


def test_block_narrows_to_its_top_face_and_stays_closed_outward() -> None:
    m = ob._block((-1.0, 1.0), (-0.5, 0.5), 2.0, 1.0, 0.0, 1.0, ob.CAR)
    # a prismatoid: h / 6 * (bottom + 4 * middle + top) = 1 / 6 * (4 + 4 * 1.5**2 + 1)
    assert _signed_volume(m) == pytest.approx(14.0 / 6.0)
    top = m.vertices[m.vertices[:, 2] > 0.5]
    np.testing.assert_allclose(np.abs(top[:, :2]), 0.5)


def test_wheel_stands_on_the_ground_with_its_axis_across() -> None:
    m = ob._wheel(1.0, 0.5, 0.3, 0.2, ob.CAR, resolution=8)
    np.testing.assert_allclose(m.vertices.min(axis=0), [0.7, 0.4, 0.0], atol=1e-12)
    np.testing.assert_allclose(m.vertices.max(axis=0), [1.3, 0.6, 0.6], atol=1e-12)
    # an octagonal prism 0.2 m wide, outward-facing
    assert _signed_volume(m) == pytest.approx(0.5 * 8 * 0.3**2 * np.sin(2 * np.pi / 8) * 0.2)


def test_rod_matches_the_geometry_beam() -> None:
    from poleimage.sim.geometry import beam

    for p1 in [(3.0, 4.0, 1.0), (0.1, 0.2, 5.0), (-5.0, 0.3, -0.2)]:
        a, b = beam((0.0, 0.0, 1.0), p1, 0.1, 11), ob._rod((0.0, 0.0, 1.0), p1, 0.1, 11)
        np.testing.assert_allclose(b.vertices, a.vertices, atol=1e-12)
        assert (b.triangles == a.triangles).all() and (b.labels == 11).all()


@pytest.mark.parametrize("kind", ["sedan", "hatchback", "estate", "suv"])
def test_car_is_as_long_wide_and_tall_as_drawn(kind: str) -> None:
    shape = ob.CAR_SHAPES[kind]
    u = np.random.default_rng(4).uniform(size=3)  # the first three draws: length, width, height
    ranges = (shape.length, shape.width, shape.height)
    expect = [lo + (hi - lo) * x for (lo, hi), x in zip(ranges, u, strict=True)]
    car = ob.make_vehicle(kind, np.random.default_rng(4))
    assert set(ob.semantic(car.mesh.labels).tolist()) == {ob.CAR} and car.kind == kind
    assert ((car.mesh.labels & ob.GLASS) != 0).sum() == 8  # the cabin's sides, front and back are its windows
    np.testing.assert_allclose(_size(car), expect, atol=1e-9)  # wheels stay inside the body's outline
    x0, x1, y0, y1 = car.extent
    assert x0 == pytest.approx(-x1) and y0 == pytest.approx(-y1)  # the footprint is centred on the origin
    assert car.mesh.vertices[:, 2].min() == pytest.approx(0.0)  # on its wheels
    assert car.mesh.n_triangles == 3 * 12 + 4 * 32


def test_bus_is_twelve_metres_with_its_roof_unit() -> None:
    u = np.random.default_rng(9).uniform(size=3)
    bus = ob.make_vehicle("bus", np.random.default_rng(9))
    assert set(bus.mesh.labels.tolist()) == {ob.BUS}
    expect = (11.8 + 0.4 * u[0], 2.5 + 0.05 * u[1], 2.95 + 0.25 * u[2] + 0.28)  # the unit: 0.3 m, 2 cm sunk
    np.testing.assert_allclose(_size(bus), expect, atol=1e-9)


def test_box_truck_has_a_cab_apart_from_its_cargo_box() -> None:
    u = np.random.default_rng(2).uniform(size=5)
    truck = ob.make_vehicle("box_truck", np.random.default_rng(2))
    length, width, box_h, cab_h, cab_l = (
        6.5 + 2.0 * u[0],
        2.3 + 0.2 * u[1],
        3.0 + 0.6 * u[2],
        2.5 + 0.4 * u[3],
        1.9 + 0.3 * u[4],
    )
    assert set(truck.mesh.labels.tolist()) == {ob.TRUCK}
    np.testing.assert_allclose(_size(truck), (length, width, box_h), atol=1e-9)
    v = truck.mesh.vertices
    cab = v[:, 0] > length / 2 - cab_l - 1e-9
    cargo = v[:, 0] < length / 2 - cab_l - 0.15 + 1e-9  # 15 cm behind the cab
    assert v[cab, 2].max() == pytest.approx(cab_h) and v[cargo, 2].max() == pytest.approx(box_h)
    assert (cab & cargo).sum() == 0


@pytest.mark.parametrize(
    ("kind", "label", "length", "height"),
    [
        ("van", ob.CAR, (4.8, 5.6), (1.95, 2.5)),
        ("pickup", ob.TRUCK, (5.2, 5.8), (1.8, 1.95)),
        ("caravan", ob.OTHER_VEHICLE, (5.8, 8.3), (2.4, 2.7)),  # the body and its 1.3 m drawbar
        ("trailer", ob.OTHER_VEHICLE, (3.3, 4.5), (0.9, 1.1)),
        ("bicycle", ob.BICYCLE, (1.6, 1.85), (0.95, 1.1)),
        ("motorcycle", ob.MOTORCYCLE, (1.9, 2.25), (1.0, 1.15)),
    ],
)
def test_other_vehicles_have_their_label_and_a_plausible_size(
    kind: str, label: int, length: tuple[float, float], height: tuple[float, float]
) -> None:
    for seed in range(12):
        v = ob.make_vehicle(kind, np.random.default_rng(seed))
        assert set(v.mesh.labels.tolist()) == {label}, kind
        assert length[0] <= v.length <= length[1], (kind, v.length)
        assert height[0] <= v.height <= height[1], (kind, v.height)
        assert v.mesh.vertices[:, 2].min() == pytest.approx(0.0, abs=0.03)


def test_bicycle_is_thin_and_hollow() -> None:
    bike = ob.make_vehicle("bicycle", np.random.default_rng(0))
    assert bike.width < 0.7  # the handlebar
    # tubes and tyres: a few litres, where a solid bicycle-sized block would hold half a cubic metre
    assert bike.mesh.volume() < 0.03


def test_rider_sits_on_its_vehicle_with_its_own_label() -> None:
    for kind, (rider, vehicle) in ob.RIDER_KINDS.items():
        for seed in range(8):
            m = ob.make_rider(kind, np.random.default_rng(seed))
            labels = m.mesh.labels
            assert set(labels.tolist()) == {rider, vehicle}
            v = m.mesh.vertices[m.mesh.triangles]  # (T, 3, 3)
            person, machine = v[labels == rider], v[labels == vehicle]
            assert person[..., 2].max() > machine[..., 2].max() + 0.4  # head and shoulders above the bars
            assert 1.4 < m.height < 2.1 and m.width < 1.0
            # the rider stays over the machine: within its length
            assert (
                machine[..., 0].min() - 0.05
                < person[..., 0].min()
                < person[..., 0].max()
                < machine[..., 0].max() + 0.3
            )


def test_standing_person_is_as_tall_as_drawn() -> None:
    p = ob.make_person(np.random.default_rng(0), "standing", height=1.8)
    assert p.height == pytest.approx(1.8)
    assert set(p.mesh.labels.tolist()) == {ob.PERSON}
    assert 0.3 < p.width < 0.75 and p.length < 0.6


def test_walking_person_strides_and_is_lowered_by_the_stride() -> None:
    rng = np.random.default_rng(3)
    rng.uniform()  # the width scale
    leg = 0.52 * 1.8
    stride = rng.uniform(0.32, 0.46) * leg
    p = ob.make_person(np.random.default_rng(3), "walking", height=1.8)
    assert p.height == pytest.approx(1.8 - leg + np.sqrt(leg**2 - (stride / 2) ** 2))
    feet = p.mesh.vertices[p.mesh.vertices[:, 2] < 0.05]
    assert np.ptp(feet[:, 0]) > stride  # legs apart along the way it walks


def test_children_and_adults_differ_in_height_and_build() -> None:
    kids = [ob.make_person(np.random.default_rng(s), "standing", child=True) for s in range(20)]
    adults = [ob.make_person(np.random.default_rng(s), "standing") for s in range(20)]
    assert all(0.95 <= k.height <= 1.4 for k in kids)
    assert all(1.5 <= a.height <= 1.95 for a in adults)
    assert max(k.width for k in kids) < np.median([a.width for a in adults])
    assert np.std([a.width for a in adults]) > 0.03  # builds vary, not one body scaled


def test_seated_person_rests_on_the_seat_with_feet_on_the_ground() -> None:
    for seed in range(10):
        p = ob.make_person(np.random.default_rng(seed), "sitting", seat_height=0.45)
        v = p.mesh.vertices
        seat = (np.abs(v[:, 0]) < 0.2) & (
            np.abs(v[:, 1]) < 0.3
        )  # over a seat 0.4 deep, centred under the hips
        assert v[seat, 2].min() > 0.45 - 0.02
        assert v[:, 2].min() < 0.08  # an adult's feet reach the ground from a bench
        assert p.height < 1.5  # seated: lower than standing
        assert p.kind == "sitting"


def test_person_carries_a_backpack_or_a_bag_or_pushes_a_stroller() -> None:
    plain = ob.make_person(np.random.default_rng(5), "standing")
    pack = ob.make_person(np.random.default_rng(5), "standing", carry="backpack")
    assert pack.mesh.n_triangles == plain.mesh.n_triangles + 12
    assert pack.extent[0] < plain.extent[0] - 0.05  # it sticks out behind
    pusher = ob.make_person(np.random.default_rng(5), "walking", stroller=True)
    assert pusher.kind == "stroller" and set(pusher.mesh.labels.tolist()) == {ob.PERSON}
    assert pusher.extent[1] > 1.1  # the stroller goes ahead


def test_unknown_kinds_are_refused() -> None:
    with pytest.raises(KeyError):
        ob.make_vehicle("tram", np.random.default_rng(0))
    with pytest.raises(KeyError):
        ob.make_person(np.random.default_rng(0), "lying")


def test_placed_movable_turns_about_its_origin() -> None:
    car = ob.make_vehicle("sedan", np.random.default_rng(1))
    m = car.placed((10.0, 5.0, 2.0), np.pi / 2)
    lo, hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
    np.testing.assert_allclose(hi - lo, [car.width, car.length, car.height], atol=1e-9)
    np.testing.assert_allclose((lo + hi)[:2] / 2, [10.0, 5.0], atol=1e-9)
    c = car.corners(10.0, 5.0, np.pi / 2)
    np.testing.assert_allclose(c.min(axis=0), lo[:2], atol=1e-9)
    np.testing.assert_allclose(c.max(axis=0), hi[:2], atol=1e-9)


def test_make_car_and_make_pedestrian_keep_their_labels() -> None:
    for seed in range(10):
        mesh, kind = ob.make_car((0.0, 0.0, 0.0), 0.3, np.random.default_rng(seed))
        assert kind in ob.CAR_MIX and set(ob.semantic(mesh.labels).tolist()) == {ob.CAR}
        person = ob.make_pedestrian((4.0, 1.0, 0.0), 0.3, np.random.default_rng(seed))
        assert set(person.labels.tolist()) == {ob.PERSON}
        assert person.vertices[:, 2].max() > 0.9 and np.hypot(*(person.vertices[:, :2].mean(0) - [4, 1])) < 1


def test_nuisance_is_modest_in_triangles() -> None:
    # a city session holds a thousand or two of these: they must not outweigh the static city (~1 M)
    rng = np.random.default_rng(0)
    for kind in ob.VEHICLE_KINDS:
        assert ob.make_vehicle(kind, rng).mesh.n_triangles <= 320, kind
    for kind in ob.RIDER_KINDS:
        assert ob.make_rider(kind, rng).mesh.n_triangles <= 450, kind
    assert ob.make_person(rng, "walking", carry="backpack").mesh.n_triangles <= 120
