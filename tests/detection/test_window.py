"""Windows of scans: points moved by hand-made poses, ICP on a hand-made street, and a VLP-16's tiny
town, where a window finds poles that single scans miss."""

from __future__ import annotations

import math

import numpy as np
import pytest

from poleimage.detection.window import ScanWindow, Window, WindowError, register_to, window_points
from poleimage.evaluation.detection import evaluate_detection
from poleimage.matching import pose_from_xyyaw, yaw_of
from poleimage.sim import Dataset


def test_window_points_moves_each_scan_into_the_last_ones_frame() -> None:
    # the robot drove 2 m along x and turned to face +y: the first scan's point 1 m ahead of it (world x = 1)
    # lies 1 m back along world x from the second sensor, which is that sensor's left: (0, 1)
    first = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    second = pose_from_xyyaw(2.0, 0.0, 0.0, math.pi / 2)
    a = np.array([[1.0, 0.0, 0.5, 7.0]], np.float32)  # world (1, 0, 0.5)
    b = np.array([[3.0, 0.0, -1.0, 9.0]], np.float32)
    out = window_points([a, b], [first, second])
    # the last scan's points first, as they were
    np.testing.assert_allclose(out, [[3.0, 0.0, -1.0, 9.0], [0.0, 1.0, 0.5, 7.0]], atol=1e-6)
    # the earlier scans' points beyond within_m along x or y of the last sensor left out, the last scan's kept
    np.testing.assert_allclose(window_points([a, b], [first, second], within_m=0.9), [[3.0, 0.0, -1.0, 9.0]])
    np.testing.assert_allclose(window_points([a, b], [first, second], within_m=1.0), out, atol=1e-6)
    with pytest.raises(WindowError, match="one pose per scan"):
        window_points([a, b], [first])
    with pytest.raises(WindowError, match="finite 4x4"):
        window_points([a], [np.eye(3)])


def _street(rng: np.random.Generator) -> np.ndarray:
    """A hand-made street in world coordinates (N, 4): ground, two facades with a cross wall, poles, cars."""
    parts = [np.stack([rng.uniform(-30, 30, 6000), rng.uniform(-8, 8, 6000), np.zeros(6000)], 1)]
    for y in (-8.0, 8.0):
        parts.append(np.stack([rng.uniform(-30, 30, 3000), np.full(3000, y), rng.uniform(0, 6, 3000)], 1))
    parts.append(np.stack([np.full(1000, 30.0), rng.uniform(-8, 8, 1000), rng.uniform(0, 6, 1000)], 1))
    for x, y in ((-12.0, 6.0), (-3.0, -6.0), (5.0, 6.0), (14.0, -6.0), (22.0, 6.0)):
        t = rng.uniform(0, 2 * math.pi, 300)
        parts.append(np.stack([x + 0.1 * np.cos(t), y + 0.1 * np.sin(t), rng.uniform(0, 5, 300)], 1))
    for x, y in ((-7.0, -5.0), (10.0, 5.0)):
        parts.append(
            np.stack(
                [rng.uniform(x - 2, x + 2, 600), rng.uniform(y - 1, y + 1, 600), rng.uniform(0, 1.5, 600)], 1
            )
        )
    xyz = np.concatenate(parts)
    return np.concatenate([xyz, np.zeros((len(xyz), 1))], 1)


def _seen_from(world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    inv = np.linalg.inv(pose)
    out = world.copy()
    out[:, :3] = world[:, :3] @ inv[:3, :3].T + inv[:3, 3]
    return out.astype(np.float32)


def test_a_window_draws_from_the_returns_it_was_given_to_draw_from() -> None:
    a = np.array([[1.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]], np.float32)
    b = np.array([[3.0, 0.0, 0.0, 0.0], [4.0, 0.0, 0.0, 0.0], [5.0, 0.0, 0.0, 0.0]], np.float32)
    poses = tuple(pose_from_xyyaw(float(k), 0.0, 0.0, 0.0) for k in range(3))
    w = Window((a, b), poses, (np.array([True, False]), np.array([False, True, True])))
    here = np.array([[7.0, 1.0, 0.0, 0.0], [8.0, 1.0, 0.0, 0.0]], np.float32)
    got = w.drawn_with(here, np.array([False, True]))
    # the scan's own first, then the earlier ones' newest first, each moved into its frame (1 and 2 m back)
    np.testing.assert_allclose(got[:, 0], [8.0, 3.0, 4.0, -1.0])
    last = w.last(1)
    assert len(last.scans) == 1 and last.drawn is not None and last.drawn[0].tolist() == [False, True, True]
    assert len(last.poses) == 2
    with pytest.raises(WindowError, match=r"one \(N_k,\) mask per scan, got \[\(2,\)\]"):
        Window((a, b), poses, (np.array([True, False]),))
    with pytest.raises(WindowError, match="a window of 2 earlier scans has no last 3"):
        w.last(3)
    with pytest.raises(WindowError, match="does not know which of its scans' returns"):
        Window((a, b), poses).drawn_with(here, np.array([True, True]))


def test_scan_window_registers_a_scan_given_a_pose_half_a_metre_off() -> None:
    rng = np.random.default_rng(4)
    world = _street(rng)
    first, second = pose_from_xyyaw(-4.0, 0.0, 1.7, 0.0), pose_from_xyyaw(0.0, 0.5, 1.7, math.radians(3.0))
    a = _seen_from(world[rng.permutation(len(world))[:15000]], first)
    b = _seen_from(world[rng.permutation(len(world))[:15000]], second)  # other points of the same street
    off = pose_from_xyyaw(0.4, -0.3, 0.0, math.radians(2.0))
    window = ScanWindow(3)
    window.push(a, first @ off)
    scans, poses = window.push(b, second)
    assert len(scans) == 2 and scans[1] is b
    np.testing.assert_array_equal(poses[1], second)
    assert np.hypot(*(poses[0][:2, 3] - first[:2, 3])) < 0.03
    assert abs(yaw_of(poses[0]) - yaw_of(first)) < math.radians(0.1)
    # without registration, the poses as given
    plain = ScanWindow(3, register=False)
    plain.push(a, first @ off)
    np.testing.assert_allclose(plain.push(b, second)[1][0], first @ off, atol=1e-12)


def test_scan_window_keeps_its_size_and_starts_again_where_a_scan_does_not_register() -> None:
    rng = np.random.default_rng(5)
    world = _street(rng)
    window = ScanWindow(2)
    poses = [pose_from_xyyaw(-4.0 + 2.0 * k, 0.0, 1.7, 0.0) for k in range(3)]
    for k, pose in enumerate(poses):
        scans, _ = window.push(_seen_from(world[rng.permutation(len(world))[:12000]], pose), pose)
        assert len(scans) == min(k + 1, 2)
    # a scan of somewhere else altogether (scattered points, nothing of the street): no pairs, left alone
    elsewhere = np.concatenate([rng.uniform(-40, 40, (5000, 3)), np.zeros((5000, 1))], 1).astype(np.float32)
    assert register_to(elsewhere, scans[-1], np.eye(4)) is None
    scans, _ = window.push(elsewhere, poses[-1])
    assert len(scans) == 1 and scans[0] is elsewhere and len(window) == 1
    with pytest.raises(WindowError, match="finite 4x4"):
        window.push(elsewhere, np.full((4, 4), np.nan))
    with pytest.raises(WindowError, match="at least one scan"):
        ScanWindow(0)


def test_a_window_of_a_vlp16_finds_poles_single_scans_miss(tiny_vlp16: Dataset) -> None:
    single = evaluate_detection(tiny_vlp16).overall
    window = evaluate_detection(tiny_vlp16, window=3).overall
    # more of the poles within 20 m are seen by three scans than by one, and more of them found
    assert window.gt > single.gt and window.found > single.found + 20
    # and more surely: single scans 0.864 precise, windows of 3 0.914 (0.812 and 0.910 with the ground of
    # before 2026-12-24, which took a crown's underside for the ground: the crown columns windows mended);
    # recall 0.909 of the 164 poles three scans saw, single scans 0.913 of the 127 one saw
    assert window.precision > single.precision + 0.04 and window.recall >= 0.9
    # poses half a metre and 2 degrees off (a pose prior's) stack the scans into a blur; ICP recovers them
    noisy = evaluate_detection(tiny_vlp16, window=3, pose_noise=(0.5, 2.0)).overall
    report = evaluate_detection(tiny_vlp16, window=3, pose_noise=(0.5, 2.0), register=True)
    registered = report.overall
    assert report.to_json()["window"] == {
        "scans": 3,
        "pose_noise_m": 0.5,
        "pose_noise_deg": 2.0,
        "registered": True,
    }
    assert noisy.precision < single.precision
    assert registered.found >= window.found - 5 and registered.precision > single.precision + 0.04
