"""The simulator's ground truth checked against its own scans."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from poleimage.errors import DatasetError, SimulationError
from poleimage.sim import Dataset, SessionData, SimConfig, load_dataset, simulate
from poleimage.sim.city import NUISANCE_UID0, City, build_city
from poleimage.sim.config import CHANGE_KINDS

SITE_RADIUS_M = 20.0  # scans this close to a change's site are the ones that could see it


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_same_seed_gives_same_bytes(tmp_path: Path) -> None:
    cfg = SimConfig.preset("tiny", seed=5)
    simulate(cfg, tmp_path / "a")
    # a second run in another process, with another hash seed: no order may depend on set or dict hashing
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    cmd = [
        sys.executable,
        "-m",
        "poleimage.cli",
        "sim",
        "--out",
        str(tmp_path / "b"),
        "--size",
        "tiny",
        "--seed",
        "5",
    ]
    subprocess.run(cmd, check=True, env=env, capture_output=True)
    a, b = _tree_digest(tmp_path / "a"), _tree_digest(tmp_path / "b")
    assert len(a) > 60 and a == b
    assert len(load_dataset(tmp_path / "a").changes) > 0  # the change placement is covered too
    simulate(SimConfig.preset("tiny", seed=6), tmp_path / "c")
    assert _tree_digest(tmp_path / "c") != a


def test_simulate_refuses_non_empty_folder(tmp_path: Path) -> None:
    (tmp_path / "x.txt").write_text("keep me")
    with pytest.raises(SimulationError, match="not empty"):
        simulate(SimConfig.preset("tiny"), tmp_path)
    with pytest.raises(SimulationError, match="holds no data set"):
        simulate(SimConfig.preset("tiny"), tmp_path, overwrite=True)
    assert (tmp_path / "x.txt").read_text() == "keep me"


def test_overwrite_replaces_a_data_set(tmp_path: Path) -> None:
    simulate(SimConfig.preset("tiny", seed=1), tmp_path)
    (tmp_path / "stale.txt").write_text("x")
    ds = simulate(SimConfig.preset("tiny", seed=2), tmp_path, overwrite=True)
    assert ds.config is not None and ds.config.seed == 2 and not (tmp_path / "stale.txt").exists()


def test_one_session_without_changes_simulates(tmp_path: Path) -> None:
    cfg = SimConfig.preset("tiny").model_copy(
        update={
            "sessions": SimConfig.preset("tiny").sessions.model_copy(update={"count": 1}),
            "changes": SimConfig.preset("tiny").changes.model_copy(update={"per_session": 0}),
        }
    )
    ds = simulate(cfg, tmp_path)
    assert len(ds.sessions) == 1 and ds.changes == [] and len(ds.sessions[0]) > 0


def test_layout_is_kitti_with_ground_truth(small_dataset: Dataset) -> None:
    root = small_dataset.root
    assert [s.name for s in small_dataset.sessions] == ["session_00", "session_01", "session_02"]
    for s in small_dataset.sessions:
        n = len(s)
        assert n == 65
        assert len(list((root / s.name / "velodyne").glob("*.bin"))) == n
        assert len(list((root / s.name / "labels").glob("*.label"))) == n
        assert len((root / s.name / "poses.txt").read_text().splitlines()) == n
        assert len(s.visibility) == n
        for name in ("poles.json", "poles_gt.csv", "objects.json", "visibility.json"):
            assert (root / s.name / name).exists()
        scan = s.scan(0)
        sem, inst = s.labels(0)
        assert scan.points.dtype == np.float32 and scan.points.shape[1] == 4
        assert len(sem) == len(scan) == len(inst)
        assert scan.points[:, 3].min() >= 0.0 and scan.points[:, 3].max() <= 0.99


def test_label_files_carry_every_vehicle_and_person_class(small_dataset: Dataset) -> None:
    from poleimage.sim import objects as ob

    movable = set(ob.VEHICLE_LABELS) | set(ob.PERSON_LABELS)
    assert movable == {10, 11, 13, 15, 18, 20, 30, 31, 32}
    seen: set[int] = set()
    for s in small_dataset.sessions:
        in_session: set[int] = set()
        for i in range(len(s)):
            sem, inst = s.labels(i)
            mine = np.isin(sem, list(movable))
            assert (inst[mine] >= NUISANCE_UID0).all()  # every vehicle and person return is nuisance
            in_session |= set(np.unique(sem[mine]).tolist())
        # every session has cars, trucks, bicycles and people; the rare kinds (buses, riders) may miss one
        # of a small town's 65-scan drives, never the data set
        assert {10, 11, 18, 30} <= in_session, s.name
        seen |= in_session
    assert seen == movable


@pytest.fixture(scope="module")
def default_city() -> City:
    return build_city(SimConfig().city, np.random.default_rng([0, 1]))


def test_default_city_has_kilometres_of_road_and_repeating_pole_models(default_city: City) -> None:
    city = default_city
    assert city.road_length_m > 3000
    poles = city.poles()
    kinds = {p.pole.kind for p in poles if p.pole is not None}
    assert kinds == {"streetlight", "utility", "sign", "traffic_light", "bollard", "tree"}
    models = [p.pole.model for p in poles if p.pole is not None and p.pole.kind != "tree"]
    assert len(models) > 300 and len(set(models)) <= 9  # few shared models: poles look alike
    furniture = {o.kind for o in city.objects}
    assert {
        "building",
        "bench",
        "bin",
        "hydrant",
        "bike_rack",
        "bus_shelter",
        "fence",
        "wall",
        "hedge",
    } <= furniture


def test_nothing_stands_inside_a_building_and_buildings_do_not_overlap(default_city: City) -> None:
    city = default_city
    b = city.buildings
    overlap = (
        (b[:, None, 0] < b[None, :, 2])
        & (b[None, :, 0] < b[:, None, 2])
        & (b[:, None, 1] < b[None, :, 3])
        & (b[None, :, 1] < b[:, None, 3])
    )
    assert overlap.sum() == len(b)  # each building overlaps only itself
    for o in city.objects:
        if o.kind != "building":
            assert not city.in_building(o.x, o.y, 0.0)[0], o.kind
    poles = city.poles()
    for p in poles:
        assert city.zone(p.x, p.y)[0] != 0  # and no pole stands on the road
    pxy = np.array([p.xy for p in poles])
    prad = np.array([p.pole.radius for p in poles if p.pole is not None])
    for o in city.objects:
        if o.pole is None and o.footprint > 0 and o.kind != "building":
            gap = np.hypot(pxy[:, 0] - o.x, pxy[:, 1] - o.y) - prad - o.footprint
            assert gap.min() > 0, o.kind  # furniture, shelters and shrubs keep clear of every pole


def test_bus_shelters_open_toward_the_road(default_city: City) -> None:
    shelters = [o for o in default_city.objects if o.kind == "bus_shelter"]
    assert shelters
    for o in shelters:
        st, side = default_city.nearest_street(o.x, o.y)
        back_wall = o.mesh.vertices[8:16].mean(axis=0)  # the shelter's second box (8 corners) is its back
        toward = np.array([np.cos(st.toward_road(side)), np.sin(st.toward_road(side))])
        assert np.dot(back_wall[:2] - [o.x, o.y], toward) < 0  # the back wall stands away from the road


def test_static_id_budget_overflow_raises_simulation_error(default_city: City) -> None:
    from poleimage.sim.city import City as CityType

    city = CityType(**{**default_city.__dict__, "objects": [], "next_uid": NUISANCE_UID0})
    with pytest.raises(SimulationError, match="16-bit instance ids"):
        city.new_uid()


def test_sessions_drive_different_trajectories(small_dataset: Dataset) -> None:
    p = [s.poses[:, :2, 3] for s in small_dataset.sessions]
    for a in range(len(p)):
        for b in range(a + 1, len(p)):
            assert not np.allclose(p[a][:10], p[b][:10], atol=1.0)
    seasons = [s.season for s in small_dataset.sessions]
    assert seasons[0] == "summer" and len(set(seasons)) == 3


def _world(s: SessionData, i: int) -> np.ndarray:
    return s.scan(i).world_xyz()


def test_visible_poles_have_points_on_them(small_dataset: Dataset) -> None:
    checked = 0
    for s in small_dataset.sessions:
        poles = {p.id: p for p in s.poles}
        for i in range(0, len(s), 8):
            xyz = _world(s, i)
            for v in s.visibility[i]:
                p = poles[v.pole_id]
                d = np.hypot(xyz[:, 0] - p.x, xyz[:, 1] - p.y)
                band = (xyz[:, 2] > p.z - 0.1) & (xyz[:, 2] < p.z + p.height + 0.1)
                near = int((band & (d < p.radius + 0.1)).sum())
                assert near >= 1, f"{s.name} scan {i}: pole {p.id} listed with {v.points} points, none found"
                if p.kind != "tree" and v.points >= 10:
                    assert near >= 0.8 * v.points
                checked += 1
    assert checked > 200


def test_poles_not_listed_have_no_points_on_their_shaft(small_dataset: Dataset) -> None:
    s = small_dataset.sessions[0]
    empty_checked = 0
    for i in range(0, len(s), 8):
        xyz = _world(s, i)
        listed = {v.pole_id for v in s.visibility[i]}
        pos = s.poses[i][:2, 3]
        for p in s.poles:
            if p.id in listed or np.hypot(p.x - pos[0], p.y - pos[1]) > 20:
                continue
            d = np.hypot(xyz[:, 0] - p.x, xyz[:, 1] - p.y)
            band = (xyz[:, 2] > p.z + 0.3) & (xyz[:, 2] < p.z + min(p.height, 1.4))
            assert int((band & (d < p.radius + 0.03)).sum()) == 0
            empty_checked += 1
    assert empty_checked > 0


def _object_points(
    ds: Dataset, session: int, uid: int, site: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """World points labelled as object ``uid``, and all static-world points (passers-by and parked cars
    left out), of the session's scans near ``site``."""
    s = ds.sessions[session]
    near = np.flatnonzero(np.hypot(s.poses[:, 0, 3] - site[0], s.poses[:, 1, 3] - site[1]) < SITE_RADIUS_M)
    mine, static = [np.zeros((0, 3))], [np.zeros((0, 3))]
    for i in near:
        xyz = _world(s, int(i))
        _, inst = s.labels(int(i))
        close = np.hypot(xyz[:, 0] - site[0], xyz[:, 1] - site[1]) < 4.0
        mine.append(xyz[close & (inst == uid)])
        static.append(xyz[close & (inst < NUISANCE_UID0)])
    return np.concatenate(mine), np.concatenate(static)


def _absent(surface: np.ndarray, other: np.ndarray, base_z: float) -> bool:
    """No point of ``other`` lies on the surface sampled by ``surface`` (above the ground at its base)."""
    from scipy.spatial import cKDTree

    up = other[other[:, 2] > base_z + 0.15]
    if len(up) == 0:
        return True
    d, _ = cKDTree(surface[surface[:, 2] > base_z + 0.15]).query(up)
    return int((d < 0.05).sum()) == 0


def test_each_change_is_present_in_one_session_and_not_the_other(small_dataset: Dataset) -> None:
    ds = small_dataset
    assert {c.kind for c in ds.changes} == set(CHANGE_KINDS)
    checked = 0
    sites = 0
    for c in ds.changes:
        # the map day (session 0) holds none of the changes; each persists, and nothing changes twice
        before, after = 0, c.session
        appears = c.kind in ("object_added", "object_moved", "pole_added")
        vanishes = c.kind in ("object_removed", "object_moved", "pole_removed")
        sites += int(appears) + int(vanishes)
        if appears:
            obj_after, _ = _object_points(ds, after, c.object_id, c.position)
            obj_before, all_before = _object_points(ds, before, c.object_id, c.position)
            if len(obj_after) >= 5 and len(all_before) >= 200:
                assert c.kind == "object_moved" or len(obj_before) == 0
                assert _absent(obj_after, all_before, c.position[2]), c
                checked += 1
        if vanishes:
            site = c.from_position or c.position
            obj_before, _ = _object_points(ds, before, c.object_id, site)
            obj_after, all_after = _object_points(ds, after, c.object_id, site)
            if len(obj_before) >= 5 and len(all_after) >= 200:
                assert c.kind == "object_moved" or len(obj_after) == 0
                assert _absent(obj_before, all_after, site[2]), c
                checked += 1
    assert checked >= 0.8 * sites  # the rest were hidden from one of the drives (parked cars, distance)


def test_changes_persist_in_later_sessions(small_dataset: Dataset) -> None:
    ds = small_dataset
    ids = [{p.id for p in s.poles} for s in ds.sessions]
    for c in ds.changes:
        for later in range(c.session, len(ds.sessions)):
            if c.kind == "pole_removed":
                assert c.pole_id not in ids[later]
            if c.kind == "pole_added":
                assert c.pole_id in ids[later]
        if c.kind == "pole_removed":
            assert c.pole_id in ids[c.session - 1]
        if c.kind == "pole_added":
            assert c.pole_id not in ids[c.session - 1]
    for c in ds.changes:
        assert c.volume_m3 > 0 and c.session >= 1


def test_object_changes_lie_within_3m_of_their_pole(small_dataset: Dataset) -> None:
    ds = small_dataset
    for c in ds.changes:
        if not c.kind.startswith("object"):
            continue
        pole = ds.sessions[c.session].pole(c.pole_id)
        for site in (c.position, c.from_position):
            if site is not None:
                assert np.hypot(site[0] - pole.x, site[1] - pole.y) <= 3.0, c
        assert c.distance_to_pole_m <= 3.0 and c.pole_id in c.poles_within_3m


def test_every_object_and_pole_changes_at_most_once(small_dataset: Dataset) -> None:
    objects = [c.object_id for c in small_dataset.changes]
    assert len(objects) == len(set(objects))
    poles = [c.pole_id for c in small_dataset.changes]
    assert len(poles) == len(set(poles))


def test_load_dataset_reads_real_kitti_layout(real_data: Path) -> None:
    ds = load_dataset(real_data / "kitti00")
    assert not ds.simulated and len(ds.sessions) == 1
    s = ds.sessions[0]
    assert s.frames == [0, 1, 2, 3, 4, 5, 15, 94, 95, 198, 199]
    assert s.poses.shape == (11, 4, 4) and len(s.poles) == 598
    assert len(s.scan(0)) == 124668


def test_load_dataset_missing_folder_raises(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such folder"):
        load_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="neither"):
        load_dataset(tmp_path / "empty")
