"""The localisation policy (``poleimage.matching.localise``) over a map in memory: a prior, the whole map,
tracking from the robot's last poses, one pole, and no pose where nothing can tell."""

from __future__ import annotations

import math

import numpy as np
import pytest

from poleimage.matching import MapPoles, PairIndex, pose_from_xyyaw, yaw_of
from poleimage.matching.localise import (
    TRACK_MAX_FRAMES,
    TRACK_RADIUS_M,
    PosePrior,
    Stamp,
    TrackPoint,
    localise,
    predicted_pose,
)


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


def _track(*poses: np.ndarray | None, now: int = 10) -> list[TrackPoint]:
    """Scans before frame ``now``, newest first: frames now - 1, now - 2, ..."""
    return [TrackPoint(p, Stamp(frame=now - 1 - k)) for k, p in enumerate(poses)]


def test_predicted_pose_carries_the_last_motion_on() -> None:
    a = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    b = pose_from_xyyaw(1.0, 0.0, 0.0, math.radians(2.0))
    # frames 9 (unposed), 8 (b), 7 (unposed), 6 (a); this is frame 10
    pred = predicted_pose(_track(None, b, None, a), Stamp(frame=10))
    assert pred is not None and (pred.steps, pred.moving, pred.right_after) == (1.0, True, False)
    # a -> b took 2 frames (1 m, 2 degrees): 2 frames on from b go another 1 m and 2 degrees
    assert math.degrees(yaw_of(pred.pose)) == pytest.approx(4.0)
    np.testing.assert_allclose(pred.pose, b @ pose_from_xyyaw(1.0, 0.0, 0.0, math.radians(2.0)), atol=1e-12)
    # b at frame 7, a at 6: a motion of one frame each, 3 frames on: 3 m and 6 degrees more
    pred = predicted_pose(_track(None, None, b, a), Stamp(frame=10))
    assert pred is not None and (pred.steps, pred.moving) == (3.0, True)
    assert math.degrees(yaw_of(pred.pose)) == pytest.approx(8.0)
    np.testing.assert_allclose(pred.pose, b @ pose_from_xyyaw(3.0, 0.0, 0.0, math.radians(6.0)), atol=1e-12)
    assert predicted_pose(_track(None, None), Stamp(frame=10)) is None
    only = predicted_pose(_track(b), Stamp(frame=10))
    assert only is not None and only.steps == 1.0 and not only.moving and only.pose is b


def test_predicted_pose_goes_by_time_where_the_scans_say_it() -> None:
    a = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    b = pose_from_xyyaw(2.0, 0.0, 0.0, 0.0)
    # 2 m in 0.2 s, then 0.3 s more: 3 m on, whatever the frame numbers say
    recent = [TrackPoint(b, Stamp(100.2, frame=5)), TrackPoint(a, Stamp(100.0, frame=4))]
    pred = predicted_pose(recent, Stamp(100.5, frame=6))
    assert pred is not None and pred.steps == pytest.approx(1.5)
    np.testing.assert_allclose(pred.pose[:2, 3], [5.0, 0.0], atol=1e-9)
    # a folder's start time on every scan says nothing: the frames tell
    same = [TrackPoint(b, Stamp(100.0, frame=5)), TrackPoint(a, Stamp(100.0, frame=4))]
    pred = predicted_pose(same, Stamp(100.0, frame=6))
    assert pred is not None and pred.steps == pytest.approx(1.0)
    np.testing.assert_allclose(pred.pose[:2, 3], [4.0, 0.0], atol=1e-9)


def test_no_track_without_knowing_how_far_the_robot_went() -> None:
    a = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    b = pose_from_xyyaw(1.0, 0.0, 0.0, 0.0)
    # neither a time nor a frame: the upload order says nothing of the time between
    assert predicted_pose([TrackPoint(b, Stamp()), TrackPoint(a, Stamp())], Stamp()) is None
    assert predicted_pose(_track(b, a), Stamp()) is None
    # the case: frames 95 posed, then 198 uploaded next: 103 frames since the last posed scan
    assert (
        predicted_pose([TrackPoint(b, Stamp(frame=95)), TrackPoint(a, Stamp(frame=94))], Stamp(frame=198))
        is None
    )
    ba = [TrackPoint(b, Stamp(frame=10)), TrackPoint(a, Stamp(frame=9))]
    assert predicted_pose(ba, Stamp(frame=10 + TRACK_MAX_FRAMES)) is not None
    assert predicted_pose(ba, Stamp(frame=11 + TRACK_MAX_FRAMES)) is None
    # seconds: 3 s is the most
    assert predicted_pose([TrackPoint(b, Stamp(10.0))], Stamp(13.0)) is not None
    assert predicted_pose([TrackPoint(b, Stamp(10.0))], Stamp(13.5)) is None
    # scans uploaded out of order: only those taken before this one predict it
    late = [TrackPoint(b, Stamp(frame=20)), TrackPoint(a, Stamp(frame=3))]
    pred = predicted_pose(late, Stamp(frame=4))
    assert pred is not None and pred.pose is a and not pred.moving
    # a motion over 0.01 s carried on over 2 s: not trusted
    quick = [TrackPoint(b, Stamp(10.01)), TrackPoint(a, Stamp(10.0))]
    assert predicted_pose(quick, Stamp(12.0)) is None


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
    out = localise(xy, z, desc, m, recent=lambda: _track(None, None), stamp=Stamp(frame=10))
    assert out.identification.pose is None and out.identification.matched == 0 and not out.rows
    assert [a for a, _ in m.asked] == ["mapped"]


def test_the_robot_is_tracked_from_its_last_poses_with_two_poles() -> None:
    m = ArrayMap(np.array([[10.0, 0.0], [0.0, 10.0], [-10.0, 3.0], [30.0, 30.0]]))
    before, last = pose_from_xyyaw(-2.0, 0.0, 0.0, 0.0), pose_from_xyyaw(-1.0, 0.0, 0.0, 0.0)
    now = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    xy, z, desc = _seen(m, now, [0, 1])
    out = localise(
        xy, z, desc, m, recent=lambda: _track(last, before), stamp=Stamp(frame=10), max_range_m=20.0
    )
    ident = out.identification
    assert ident.source == "tracked" and ident.matched == 2
    np.testing.assert_allclose(ident.pose[:2, 3], [0.0, 0.0], atol=1e-6)  # type: ignore[index]
    assert ("mapped_near", 20.0 + 6.0 + TRACK_RADIUS_M) in m.asked  # a steady motion: 4 m compete


def test_one_pole_fixes_the_pose_only_alone_and_right_after_a_posed_scan() -> None:
    lone = ArrayMap(np.array([[8.0, 1.0], [40.0, 0.0], [0.0, 40.0]]))
    before, last = pose_from_xyyaw(-2.0, 0.0, 0.0, 0.0), pose_from_xyyaw(-1.0, 0.0, 0.0, 0.0)
    now = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    xy, z, desc = _seen(lone, now, [0])
    out = localise(xy, z, desc, lone, recent=lambda: _track(last, before), stamp=Stamp(frame=10))
    assert out.identification.source == "tracked" and out.identification.matched == 1
    # another map pole 3 m from it: one pole cannot tell which
    crowded = ArrayMap(np.array([[8.0, 1.0], [8.0, 4.0], [40.0, 0.0]]))
    xy, z, desc = _seen(crowded, now, [0])
    assert (
        localise(
            xy, z, desc, crowded, recent=lambda: _track(last, before), stamp=Stamp(frame=10)
        ).identification.pose
        is None
    )
    # two scans since the last posed one: the prediction is not trusted for one pole
    xy, z, desc = _seen(lone, now, [0])
    assert (
        localise(
            xy, z, desc, lone, recent=lambda: _track(None, last, before), stamp=Stamp(frame=10)
        ).identification.pose
        is None
    )
    # ... nor where the motion was as long (frames 8 and 6 posed, 9 and 7 not: one step of it) but the
    # robot's scan just before this one went unposed: it may have turned there
    far = pose_from_xyyaw(-2.0, 0.0, 0.0, 0.0)
    two = pose_from_xyyaw(-4.0, 0.0, 0.0, 0.0)
    pred = predicted_pose(_track(None, far, None, two), Stamp(frame=10))
    assert pred is not None and pred.steps == 1.0 and pred.moving and not pred.right_after
    np.testing.assert_allclose(pred.pose, now, atol=1e-12)
    assert (
        localise(
            xy, z, desc, lone, recent=lambda: _track(None, far, None, two), stamp=Stamp(frame=10)
        ).identification.pose
        is None
    )


def test_scans_far_apart_uploaded_one_after_the_other_are_not_tracked_over() -> None:
    # the robot drove 1 m a frame along x; frame 95 was its last posed scan, this one is frame 198, 100 m on.
    # Two map poles stand where carrying the motion on by one scan would put them (the upload order taken
    # for the timing): they would be matched, and the pose come out 100 m wrong.
    before, last = pose_from_xyyaw(94.0, 0.0, 0.0, 0.0), pose_from_xyyaw(95.0, 0.0, 0.0, 0.0)
    truth, wrong = pose_from_xyyaw(198.0, 0.0, 0.0, 0.0), pose_from_xyyaw(96.0, 0.0, 0.0, 0.0)
    m = ArrayMap(np.array([[104.0, 3.0], [100.0, -4.0], [500.0, 500.0]]))
    xy, z, desc = _seen(m, wrong, [0, 1])  # what the scan at ``truth`` sees, by a look-alike street
    assert truth[0, 3] - wrong[0, 3] > 100.0
    recent = [TrackPoint(last, Stamp(frame=95)), TrackPoint(before, Stamp(frame=94))]
    out = localise(xy, z, desc, m, recent=lambda: recent, stamp=Stamp(frame=198), max_range_m=20.0)
    assert out.identification.pose is None and out.identification.matched == 0
    # the same scan right after frame 95: tracked, matched to both
    out = localise(xy, z, desc, m, recent=lambda: recent, stamp=Stamp(frame=96), max_range_m=20.0)
    assert out.identification.source == "tracked" and out.identification.matched == 2


def test_with_no_motion_known_the_robot_is_tracked_only_on_the_scan_right_after_its_posed_one() -> None:
    # one posed scan (frame 5); this scan sees two poles as they stand from that pose. Right after it, the
    # robot is looked for there; nine frames on it may be anywhere (a VLP-16 was 72 m on), and an unposed
    # scan between leaves its motion as unknown
    last = pose_from_xyyaw(5.0, 0.0, 0.0, 0.0)
    m = ArrayMap(np.array([[9.0, 3.0], [12.0, -4.0], [500.0, 500.0]]))
    xy, z, desc = _seen(m, last, [0, 1])
    posed = TrackPoint(last, Stamp(frame=5))
    near = localise(xy, z, desc, m, recent=lambda: [posed], stamp=Stamp(frame=6), max_range_m=20.0)
    assert near.identification.source == "tracked" and near.identification.matched == 2
    far = localise(xy, z, desc, m, recent=lambda: [posed], stamp=Stamp(frame=14), max_range_m=20.0)
    assert far.identification.pose is None and far.identification.matched == 0
    between = [TrackPoint(None, Stamp(frame=6)), posed]
    out = localise(xy, z, desc, m, recent=lambda: between, stamp=Stamp(frame=7), max_range_m=20.0)
    assert out.identification.pose is None


def test_a_motion_carried_on_through_a_turn_is_no_proof_against_the_place_further_on() -> None:
    # streetlights every 8 m along y = 6, all alike but for their descriptors. The robot was posed heading
    # north at frame 2 and east at frame 9, round a corner; carrying that motion on by a seventh puts it at
    # (11, -1) turned 13 degrees, but it drove on 8 m, to (18, 0), and sees the lights at x = 16 and 24.
    # Within the 4 m of the prediction, the pair at x = 8 and 16 takes them (8 m off); the right place,
    # 7 m from the prediction, explains them as well: no pose
    x = np.arange(-16.0, 65.0, 8.0)
    m = ArrayMap(np.stack([x, np.full_like(x, 6.0)], 1))
    prev, last = pose_from_xyyaw(3.0, -7.0, 0.0, math.pi / 2), pose_from_xyyaw(10.0, 0.0, 0.0, 0.0)
    recent = [TrackPoint(last, Stamp(frame=9)), TrackPoint(prev, Stamp(frame=2))]
    pred = predicted_pose(recent, Stamp(frame=10))
    assert pred is not None and pred.moving and pred.right_after
    np.testing.assert_allclose(pred.pose[:2, 3], [11.0, -1.0], atol=1e-9)
    assert math.degrees(yaw_of(pred.pose)) == pytest.approx(-90.0 / 7)
    xy, z, desc = _seen(m, pose_from_xyyaw(18.0, 0.0, 0.0, 0.0), [4, 5])
    out = localise(xy, z, desc, m, recent=lambda: recent, stamp=Stamp(frame=10), max_range_m=20.0)
    assert out.identification.pose is None and out.identification.matched == 0


def test_a_tracked_scan_may_see_more_poles_than_the_map_holds() -> None:
    # three map poles seen, and six poles the map lacks (a sparse sensor's map drive left them out, or
    # they are false): a third of the detections explained is no place in the whole map (half are asked
    # for), but right after a posed scan, within the prediction's radius, it is
    m = ArrayMap(np.array([[10.0, 0.0], [0.0, 10.0], [-10.0, 3.0], [60.0, 60.0]]))
    before, last = pose_from_xyyaw(-2.0, 0.0, 0.0, 0.0), pose_from_xyyaw(-1.0, 0.0, 0.0, 0.0)
    now = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    xy, z, desc = _seen(m, now, [0, 1, 2])
    unmapped = np.array([[5.0, -6.0], [-4.0, -8.0], [14.0, 9.0], [-15.0, -2.0], [3.0, 17.0], [20.0, -12.0]])
    rng = np.random.default_rng(5)
    other = rng.normal(size=(len(unmapped), desc.shape[1])).astype(np.float32)
    xy = np.vstack([xy, unmapped])
    z = np.zeros(len(xy))
    desc = np.vstack([desc, other / np.linalg.norm(other, axis=1, keepdims=True)])
    alone = localise(xy, z, desc, m, max_range_m=25.0)
    assert alone.identification.pose is None
    out = localise(
        xy, z, desc, m, recent=lambda: _track(last, before), stamp=Stamp(frame=10), max_range_m=25.0
    )
    assert out.identification.source == "tracked" and out.identification.matched == 3
    np.testing.assert_allclose(out.identification.pose[:2, 3], [0.0, 0.0], atol=1e-6)  # type: ignore[index]


def test_two_poles_track_the_robot_only_right_after_a_posed_scan() -> None:
    # the robot drove 1 m a frame; frames 7 and 8 posed, frame 9 not: this scan (frame 10) is predicted
    # two steps on. Two poles are too few to stand on so far from the last pose (a VLP-16 took a pair for
    # another, 2.5 m off); three are enough
    m = ArrayMap(np.array([[10.0, 0.0], [0.0, 10.0], [-10.0, 3.0], [60.0, 60.0]]))
    before, last = pose_from_xyyaw(-3.0, 0.0, 0.0, 0.0), pose_from_xyyaw(-2.0, 0.0, 0.0, 0.0)
    now = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    pred = predicted_pose(_track(None, last, before), Stamp(frame=10))
    assert pred is not None and pred.moving and not pred.right_after and pred.steps == 2.0
    xy, z, desc = _seen(m, now, [0, 1])
    out = localise(xy, z, desc, m, recent=lambda: _track(None, last, before), stamp=Stamp(frame=10))
    assert out.identification.pose is None and out.identification.matched == 0
    xy, z, desc = _seen(m, now, [0, 1, 2])
    out = localise(xy, z, desc, m, recent=lambda: _track(None, last, before), stamp=Stamp(frame=10))
    assert out.identification.source == "tracked" and out.identification.matched == 3


def test_one_pole_fixes_no_pose_among_many_detections() -> None:
    # the lone pole right after a posed scan fixes the pose (above); seen among four detections the map
    # explains none of, it is a fifth of them, below the quarter a tracked pose explains: no pose
    lone = ArrayMap(np.array([[8.0, 1.0], [40.0, 0.0], [0.0, 40.0]]))
    before, last = pose_from_xyyaw(-2.0, 0.0, 0.0, 0.0), pose_from_xyyaw(-1.0, 0.0, 0.0, 0.0)
    now = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    xy, _z, desc = _seen(lone, now, [0])
    others = np.array([[-6.0, 5.0], [3.0, -9.0], [12.0, 12.0], [-11.0, -7.0]])
    rng = np.random.default_rng(3)
    other = rng.normal(size=(len(others), desc.shape[1])).astype(np.float32)
    many_xy = np.vstack([xy, others])
    many_desc = np.vstack([desc, other / np.linalg.norm(other, axis=1, keepdims=True)])
    recent = _track(last, before)
    out = localise(
        many_xy, np.zeros(len(many_xy)), many_desc, lone, recent=lambda: recent, stamp=Stamp(frame=10)
    )
    assert out.identification.pose is None
    # among three others it is a quarter of the detections: it does
    out = localise(
        many_xy[:4], np.zeros(4), many_desc[:4], lone, recent=lambda: recent, stamp=Stamp(frame=10)
    )
    assert out.identification.source == "tracked" and out.identification.matched == 1
