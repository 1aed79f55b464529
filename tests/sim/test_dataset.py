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
from poleimage.sim.sessions import CHANGE_KINDS

SITE_RADIUS_M = 15.0  # scans this close to a change's site are the ones that could see it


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
    assert (tmp_path / "x.txt").read_text() == "keep me"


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


def test_default_city_has_kilometres_of_road_and_repeating_pole_models(tmp_path: Path) -> None:
    from poleimage.sim.city import build_city

    city = build_city(SimConfig().city, np.random.default_rng([0, 1]))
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


def test_sessions_drive_different_trajectories(small_dataset: Dataset) -> None:
    p = [s.poses[:, :2, 3] for s in small_dataset.sessions]
    for a in range(len(p)):
        for b in range(a + 1, len(p)):
            assert not np.allclose(p[a][:10], p[b][:10], atol=1.0)
    seasons = {s.season for s in small_dataset.sessions}
    assert small_dataset.sessions[0].season == "summer" and seasons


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
    """World points labelled as object ``uid``, and all world points, of the scans near ``site``."""
    s = ds.sessions[session]
    near = np.flatnonzero(np.hypot(s.poses[:, 0, 3] - site[0], s.poses[:, 1, 3] - site[1]) < SITE_RADIUS_M)
    mine, every = [np.zeros((0, 3))], [np.zeros((0, 3))]
    for i in near:
        xyz = _world(s, int(i))
        _, inst = s.labels(int(i))
        close = np.hypot(xyz[:, 0] - site[0], xyz[:, 1] - site[1]) < 4.0
        mine.append(xyz[close & (inst == uid)])
        every.append(xyz[close])
    return np.concatenate(mine), np.concatenate(every)


def _absent(surface: np.ndarray, other: np.ndarray, base_z: float) -> bool:
    """No point of ``other`` lies on the surface sampled by ``surface`` (above the ground at its base)."""
    from scipy.spatial import cKDTree

    up = other[other[:, 2] > base_z + 0.15]
    if len(up) == 0:
        return True
    d, _ = cKDTree(surface[surface[:, 2] > base_z + 0.15]).query(up)
    return int((d < 0.06).sum()) <= max(2, len(surface) // 50)  # a passer-by may stand where it stood


def test_each_change_is_present_in_one_session_and_not_the_other(small_dataset: Dataset) -> None:
    ds = small_dataset
    assert {c.kind for c in ds.changes} == set(CHANGE_KINDS)
    checked = 0
    for c in ds.changes:
        before, after = c.session - 1, c.session
        appears = c.kind in ("object_added", "object_moved", "pole_added")
        vanishes = c.kind in ("object_removed", "object_moved", "pole_removed")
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
    assert checked >= len(ds.changes) // 2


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
        if c.kind.startswith("object"):
            assert (
                c.pole_id in c.poles_within_3m or c.distance_to_pole_m <= 3.0 or c.from_position is not None
            )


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
