"""The localisation policy (``poleimage.matching.localise``) over a map in memory: a prior, the whole map,
tracking from the robot's last poses, one pole, and no pose where nothing can tell."""

from __future__ import annotations

import math

import numpy as np
import pytest

from poleimage.matching import MapPoles, PairIndex, pose_from_xyyaw, yaw_of
from poleimage.matching.localise import TRACK_RADIUS_M, PosePrior, localise, predicted_pose


class ArrayMap:
    """A map of poles in memory; its rows are the poles' ids. Records what it was asked."""

    def __init__(self, xy: np.ndarray, candidates: np.ndarray | None = None) -> None:
        rng = np.random.default_rng(1)
        desc = rng.normal(size=(len(xy), 16)).astype(np.float32)
        self.mapped_poles = MapPoles(
            np.arange(len(xy)), xy, np.zeros(len(xy)), desc / np.linalg.norm(desc, axis=1, keepdims=True)
        )
        cand = np.zeros((0, 2)) if candidates is None else candidates
        self.all = MapPoles(
            np.arange(len(xy) + len(cand)),
            np.vstack([xy, cand]),
            np.zeros(len(xy) + len(cand)),
            np.vstack([self.mapped_poles.descriptors, np.full((len(cand), 16), np.nan, np.float32)]),
        )
        self.asked: list[tuple[str, float]] = []

    @staticmethod
    def _within(poles: MapPoles, centre: tuple[float, float], radius_m: float) -> np.ndarray:
        return np.flatnonzero(np.abs(poles.xy - centre).max(axis=1) <= radius_m)

    @staticmethod
    def _take(poles: MapPoles, k: np.ndarray) -> MapPoles:
        return MapPoles(poles.ids[k], poles.xy[k], poles.z[k], poles.descriptors[k])

    def near(self, centre: tuple[float, float], radius_m: float) -> tuple[MapPoles, list[int]]:
        self.asked.append(("near", radius_m))
        k = self._within(self.all, centre, radius_m)
        return self._take(self.all, k), [int(i) for i in self.all.ids[k]]

    def mapped(self) -> tuple[MapPoles, PairIndex]:
        self.asked.append(("mapped", math.inf))
        return self.mapped_poles, PairIndex.build(self.mapped_poles)

    def mapped_near(self, centre: tuple[float, float], radius_m: float) -> MapPoles:
        self.asked.append(("mapped_near", radius_m))
        return self._take(self.mapped_poles, self._within(self.mapped_poles, centre, radius_m))


def _seen(m: ArrayMap, pose: np.ndarray, which: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detections of map poles ``which`` from ``pose``: sensor-frame xy, z, descriptors."""
    xy = (m.mapped_poles.xy[which] - pose[:2, 3]) @ pose[:2, :2]
    return xy, np.zeros(len(which)), m.mapped_poles.descriptors[which]


def test_predicted_pose_carries_the_last_motion_on() -> None:
    a = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    b = pose_from_xyyaw(1.0, 0.0, 0.0, math.radians(2.0))
    # newest first: the last scan unposed, then b, then a scan unposed, then a
    guess, steps, moving = predicted_pose([None, b, None, a])  # type: ignore[misc]
    assert (steps, moving) == (2, True)
    # b -> a took 2 scans (1 m, 2 degrees): two more scans on from b go another 1 m and 2 degrees
    assert math.degrees(yaw_of(guess)) == pytest.approx(4.0)
    expect = b @ pose_from_xyyaw(1.0, 0.0, 0.0, math.radians(2.0))
    np.testing.assert_allclose(guess, expect, atol=1e-12)
    # three scans on from b, a motion of one scan (1 m, 2 degrees) each: 3 m and 6 degrees more
    guess, steps, moving = predicted_pose([None, None, b, a])  # type: ignore[misc]
    assert (steps, moving) == (3, True)
    assert math.degrees(yaw_of(guess)) == pytest.approx(8.0)
    np.testing.assert_allclose(guess, b @ pose_from_xyyaw(3.0, 0.0, 0.0, math.radians(6.0)), atol=1e-12)
    assert predicted_pose([None, None]) is None
    only, steps, moving = predicted_pose([b])  # type: ignore[misc]
    assert steps == 1 and not moving and only is b


def test_a_prior_matches_among_the_poles_near_it_candidates_included() -> None:
    m = ArrayMap(np.array([[10.0, 0.0], [0.0, 10.0], [-10.0, 3.0]]), candidates=np.array([[5.0, -5.0]]))
    pose = pose_from_xyyaw(0.5, 0.2, 0.0, 0.1)
    xy, _, desc = _seen(m, pose, [0, 1])
    xy = np.vstack([xy, ((np.array([5.0, -5.0]) - pose[:2, 3]) @ pose[:2, :2])[None]])
    out = localise(
        xy,
        np.zeros(3),
        np.vstack([desc, np.zeros((1, 16), np.float32)]),
        m,
        prior=PosePrior(pose, 0.5, 2.0),
        max_range_m=20.0,
    )
    assert out.identification.source == "refined"  # the prior refined by the three matched
    assert [out.rows[int(k)] for k in out.identification.match] == [0, 1, 3]
    assert m.asked == [("near", 20.0 + 6.0 + 1.5)]  # the detection range, the widest gate, 3 sigmas


def test_without_a_prior_nor_a_track_no_place_is_guessed() -> None:
    # two detections cannot fix a place in the whole map (3 agreeing are needed), and nothing tracks
    m = ArrayMap(np.array([[10.0, 0.0], [0.0, 10.0], [-10.0, 3.0], [30.0, 30.0]]))
    pose = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    xy, z, desc = _seen(m, pose, [0, 1])
    out = localise(xy, z, desc, m, recent=lambda: [None, None])
    assert out.identification.pose is None and out.identification.matched == 0 and not out.rows
    assert [a for a, _ in m.asked] == ["mapped"]


def test_the_robot_is_tracked_from_its_last_poses_with_two_poles() -> None:
    m = ArrayMap(np.array([[10.0, 0.0], [0.0, 10.0], [-10.0, 3.0], [30.0, 30.0]]))
    before, last = pose_from_xyyaw(-2.0, 0.0, 0.0, 0.0), pose_from_xyyaw(-1.0, 0.0, 0.0, 0.0)
    now = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    xy, z, desc = _seen(m, now, [0, 1])
    out = localise(xy, z, desc, m, recent=lambda: [last, before], max_range_m=20.0)
    ident = out.identification
    assert ident.source == "tracked" and ident.matched == 2
    np.testing.assert_allclose(ident.pose[:2, 3], [0.0, 0.0], atol=1e-6)  # type: ignore[index]
    assert ("mapped_near", 20.0 + 6.0 + TRACK_RADIUS_M) in m.asked


def test_one_pole_fixes_the_pose_only_alone_and_right_after_a_posed_scan() -> None:
    lone = ArrayMap(np.array([[8.0, 1.0], [40.0, 0.0], [0.0, 40.0]]))
    before, last = pose_from_xyyaw(-2.0, 0.0, 0.0, 0.0), pose_from_xyyaw(-1.0, 0.0, 0.0, 0.0)
    now = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    xy, z, desc = _seen(lone, now, [0])
    out = localise(xy, z, desc, lone, recent=lambda: [last, before])
    assert out.identification.source == "tracked" and out.identification.matched == 1
    # another map pole 3 m from it: one pole cannot tell which
    crowded = ArrayMap(np.array([[8.0, 1.0], [8.0, 4.0], [40.0, 0.0]]))
    xy, z, desc = _seen(crowded, now, [0])
    assert localise(xy, z, desc, crowded, recent=lambda: [last, before]).identification.pose is None
    # two scans since the last posed one: the prediction is not trusted for one pole
    xy, z, desc = _seen(lone, now, [0])
    assert localise(xy, z, desc, lone, recent=lambda: [None, last, before]).identification.pose is None
