"""Identification on hand-made constellations: known answers with and without a pose prior."""

from __future__ import annotations

import math

import numpy as np
import pytest

from poleimage.matching import (
    Identification,
    MapPoles,
    MatchConfig,
    chance_agreement,
    hold_out,
    identify_with_prior,
    identify_without_prior,
    pose_from_xyyaw,
    rigid_2d,
    yaw_of,
)


def test_rigid_2d_recovers_a_known_transform() -> None:
    src = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    c, s = math.cos(0.5), math.sin(0.5)
    dst = src @ np.array([[c, -s], [s, c]]).T + [3.0, -1.0]
    rot, t = rigid_2d(src, dst)
    np.testing.assert_allclose(rot, [[c, -s], [s, c]], atol=1e-12)
    np.testing.assert_allclose(t, [3.0, -1.0], atol=1e-12)


def _pose(found: Identification) -> np.ndarray:
    """The pose an identification found (failing the test where it found none)."""
    assert found.pose is not None
    return found.pose


def _world(seed: int = 0, m: int = 400) -> tuple[MapPoles, np.random.Generator]:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 400, (m, 2))
    desc = rng.normal(size=(m, 16)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    return MapPoles(np.arange(100, 100 + m), xy, np.zeros(m), desc), rng


def _observe(
    poles: MapPoles, pose: np.ndarray, rng: np.random.Generator, noise: float = 0.05
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    near = np.flatnonzero(np.linalg.norm(poles.xy - pose[:2, 3], axis=1) < 20)
    det = (poles.xy[near] - pose[:2, 3]) @ pose[:2, :2] + rng.normal(0, noise, (len(near), 2))
    desc = poles.descriptors[near] + rng.normal(0, 0.05, (len(near), 16)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    return near, det, np.full(len(near), -pose[2, 3]), desc


def test_prior_gating_identifies_every_pole_and_refines_the_pose() -> None:
    poles, rng = _world()
    true = pose_from_xyyaw(200.0, 180.0, 1.7, 0.8)
    near, det, z, desc = _observe(poles, true, rng)
    assert len(near) >= 3
    prior = pose_from_xyyaw(201.0, 179.2, 1.7, 0.8 + math.radians(2.0))
    r = identify_with_prior(det, z, desc, poles, prior, sigma_xy_m=1.0, sigma_yaw_deg=3.0)
    np.testing.assert_array_equal(r.match, near)
    assert r.source == "refined"
    assert np.hypot(*(_pose(r)[:2, 3] - true[:2, 3])) < 0.1
    assert abs(yaw_of(_pose(r)) - 0.8) < math.radians(0.5)
    assert _pose(r)[2, 3] == pytest.approx(1.7)


def test_candidates_are_identified_but_never_move_a_prior() -> None:
    # two unsurveyed candidates, their running means 1.2 m off where they stand: matched by the gate of a
    # 0.5 m prior, but the pose stays the prior's; with a surveyed pole among them, it alone refines it
    xy = np.array([[10.0, 2.0], [14.0, -3.0], [6.0, 5.0]])
    seen = xy - [0.0, 1.2]  # what the sensor at the origin sees of where they truly stand
    desc = np.full((3, 16), np.nan, np.float32)
    prior = pose_from_xyyaw(0.0, 0.0, 0.0, 0.0)
    cand = MapPoles(np.arange(2), xy[:2], np.zeros(2), desc[:2], np.array([False, False]))
    r = identify_with_prior(seen[:2], np.zeros(2), np.zeros((2, 16), np.float32), cand, prior, 0.5, 1.0)
    assert r.matched == 2 and r.source == "prior"
    np.testing.assert_array_equal(r.pose, prior)
    # the same as surveyed poles: the pose follows them (what the prior's 0.5 m allows), as before
    surveyed = MapPoles(np.arange(2), xy[:2], np.zeros(2), desc[:2])
    r = identify_with_prior(seen[:2], np.zeros(2), np.zeros((2, 16), np.float32), surveyed, prior, 0.5, 1.0)
    assert r.source == "refined" and _pose(r)[1, 3] == pytest.approx(1.2, abs=0.05)
    # one surveyed pole (at its true place) among the candidates: it alone sets the position
    truth = np.vstack([xy[:2], xy[2:] - [0.0, 1.2]])
    mixed = MapPoles(np.arange(3), truth, np.zeros(3), desc, np.array([False, False, True]))
    r = identify_with_prior(seen, np.zeros(3), np.zeros((3, 16), np.float32), mixed, prior, 0.5, 1.0)
    assert r.matched == 3 and r.source == "refined" and abs(_pose(r)[1, 3]) < 0.05


def test_once_poles_fix_the_pose_a_pole_the_map_lacks_is_not_taken_for_the_one_beside_it() -> None:
    # six mapped poles; the sensor at the origin sees five where the map has them and, instead of the sixth
    # (hidden), an unmapped pole 0.9 m from it
    xy = np.array([[10.0, 2.0], [14.0, -3.0], [-8.0, 6.0], [3.0, -12.0], [-11.0, -9.0], [6.0, 5.0]])
    seen = xy + np.array([[0.0, 0.0]] * 5 + [[0.9, 0.0]])
    poles = MapPoles(np.arange(6), xy, np.zeros(6), np.full((6, 16), np.nan, np.float32))
    prior = pose_from_xyyaw(0.3, -0.2, 0.0, math.radians(1.0))
    none = np.zeros((6, 16), np.float32)
    r = identify_with_prior(seen, np.zeros(6), none, poles, prior, 1.0, 2.0)
    assert r.source == "refined" and r.match.tolist() == [0, 1, 2, 3, 4, -1]
    assert np.hypot(*_pose(r)[:2, 3]) < 0.01  # fitted again without it (with it: 0.12 m off)
    # a gate as wide as before (the prior's, three sigmas, narrowed only by the fused uncertainties): taken
    loose = identify_with_prior(
        seen, np.zeros(6), none, poles, prior, 1.0, 2.0, MatchConfig(refined_gate_m=2.0)
    )
    assert loose.match.tolist() == [0, 1, 2, 3, 4, 5]


def test_a_pole_whose_descriptor_changed_is_still_identified_by_position() -> None:
    poles, rng = _world(1)
    true = pose_from_xyyaw(150.0, 150.0, 0.0, -1.0)
    near, det, z, desc = _observe(poles, true, rng)
    desc[0] = -desc[0]  # its surroundings changed beyond recognition
    r = identify_with_prior(det, z, desc, poles, true, 0.3, 1.0)
    np.testing.assert_array_equal(r.match, near)


def test_without_a_prior_the_constellation_gives_identities_and_pose() -> None:
    poles, rng = _world(2)
    true = pose_from_xyyaw(220.0, 240.0, 1.7, 2.5)
    near, det, z, desc = _observe(poles, true, rng)
    assert len(near) >= 3
    r = identify_without_prior(det, z, desc, poles)
    assert r.source == "estimated"
    np.testing.assert_array_equal(r.match, near)
    assert np.hypot(*(_pose(r)[:2, 3] - true[:2, 3])) < 0.1


def test_chance_agreement_by_hand() -> None:
    # four map poles with descriptors e0..e3 (and one without); detection 0 is e0 itself (rank 1 of 4,
    # p = 1/4), detection 1 is matched to pole 2 but more alike pole 1 (rank 2, p = 2/4), detection 2 is
    # unmatched: surprise ln 4 + ln 2 = ln 8, and a Gamma(2, 1) lies above it with e^-s (1 + s)
    eye = np.eye(16, dtype=np.float32)
    map_desc = np.concatenate([eye[:4], np.full((1, 16), np.nan, np.float32)])
    d1 = eye[1] + 0.9 * eye[2]
    desc = np.stack([eye[0], d1 / np.linalg.norm(d1), eye[3]])
    chance = chance_agreement(desc, map_desc, np.array([0, 2, -1]))
    assert chance == pytest.approx((1.0 + math.log(8.0)) / 8.0, rel=1e-6)
    # a pole without a descriptor says nothing: nothing judged, chance 1
    assert chance_agreement(desc, map_desc, np.array([4, -1, -1])) == 1.0
    # poles 1 and 2 described as the scan's sensor sees them, 0 and 3 by the map's references: detection
    # 1 ranks 2nd of those two (p = 2/2, no evidence), detection 0 1st of its two (p = 1/2): surprise ln 2
    described = np.array([0, 1, 1, 0, 0])
    chance = chance_agreement(desc, map_desc, np.array([0, 2, -1]), described)
    assert chance == pytest.approx((1.0 + math.log(2.0)) / 2.0, rel=1e-6)


def test_without_a_prior_a_street_the_map_lacks_is_not_taken_for_one_whose_poles_stand_alike() -> None:
    # six poles in view stand as six mapped poles do, but their surroundings are another street's: the
    # layout alone would pose the scan at the mapped street; their descriptors, no more alike than chance,
    # leave it unposed
    poles, rng = _world(3, m=800)
    true = pose_from_xyyaw(200.0, 200.0, 0.0, 0.3)
    near, det, z, own = _observe(poles, true, rng)
    assert len(near) == 6
    other = rng.normal(size=(len(det), 16)).astype(np.float32)
    other /= np.linalg.norm(other, axis=1, keepdims=True)
    layout_only = identify_without_prior(det, z, other, poles, MatchConfig(max_chance=1.0))
    np.testing.assert_array_equal(layout_only.match, near)
    assert chance_agreement(other, poles.descriptors, layout_only.match) > 0.25
    r = identify_without_prior(det, z, other, poles)
    assert r.pose is None and r.matched == 0
    # the mapped street's own surroundings: posed
    assert chance_agreement(own, poles.descriptors, near) < 1e-6
    np.testing.assert_array_equal(identify_without_prior(det, z, own, poles).match, near)
    # three in view with descriptors that say nothing: another place holds two of them at the same spacing,
    # one inlier short, within the margin: no pose even by the layout alone
    poles, rng = _world(3)
    near, det, z, _ = _observe(poles, true, rng)
    noise = rng.normal(size=(len(det), 16)).astype(np.float32)
    noise /= np.linalg.norm(noise, axis=1, keepdims=True)
    assert len(near) == 3
    assert identify_without_prior(det, z, noise, poles, MatchConfig(max_chance=1.0)).pose is None


def test_tracked_with_no_motion_known_the_place_must_stand_out_among_those_further_on() -> None:
    # streetlights every 8 m, all alike; the robot's last pose at x = 10 and no motion known; it is at
    # x = 14.5 now and sees two of them. Within 4 m of the guess only x = 6.5 puts them on map poles (8 m
    # off); x = 14.5 does as well 4.5 m away: with the places up to 8 m away competing, no pose
    x = np.arange(0.0, 41.0, 8.0)
    xy = np.stack([x, np.full_like(x, 6.0)], 1)
    desc = np.tile(np.eye(16, dtype=np.float32)[0], (len(xy), 1))
    poles = MapPoles(np.arange(len(xy)), xy, np.zeros(len(xy)), desc)
    det = xy[[1, 2]] - [14.5, 0.0]
    guess = pose_from_xyyaw(10.0, 0.0, 0.0, 0.0)
    cfg = MatchConfig(min_inliers=2)
    args = (det, np.zeros(2), desc[:2], poles, cfg)
    wrong = identify_without_prior(*args, around=(guess, 4.0, 30.0))
    assert wrong.source == "tracked" and _pose(wrong)[0, 3] == pytest.approx(6.5)
    r = identify_without_prior(*args, around=(guess, 4.0, 30.0), aliases_m=8.0)
    assert r.pose is None and r.source == "none"


def test_without_a_prior_a_repeating_street_is_not_claimed() -> None:
    # streetlights every 25 m on both sides of a straight street, all alike: every stretch looks the same
    x = np.arange(0.0, 500.0, 25.0)
    xy = np.concatenate([np.stack([x, np.full_like(x, 6.0)], 1), np.stack([x, np.full_like(x, -6.0)], 1)])
    desc = np.tile(np.eye(16, dtype=np.float32)[0], (len(xy), 1))
    poles = MapPoles(np.arange(len(xy)), xy, np.zeros(len(xy)), desc)
    true = pose_from_xyyaw(240.0, 0.0, 0.0, 0.0)
    near = np.flatnonzero(np.linalg.norm(xy - [240.0, 0.0], axis=1) < 20)
    det = xy[near] - [240.0, 0.0]
    r = identify_without_prior(det, np.zeros(len(det)), desc[near], poles)
    assert r.pose is None and r.matched == 0 and r.source == "none"
    # one pole out of step (a sign post): the place scores one inlier (and its descriptor) above the next
    # stretch, within the margin a missed or a false detection can make up: not claimed
    sign, hydrant = [[243.0, 8.0]], [[236.5, -8.5]]
    xy2 = np.concatenate([xy, sign])
    poles2 = MapPoles(np.arange(len(xy2)), xy2, np.zeros(len(xy2)), np.concatenate([desc, desc[:1]]))
    det2 = np.concatenate([det, [[3.0, 8.0]]])
    r2 = identify_without_prior(det2, np.zeros(len(det2)), np.concatenate([desc[near], desc[:1]]), poles2)
    assert r2.pose is None
    loose = identify_without_prior(
        det2,
        np.zeros(len(det2)),
        np.concatenate([desc[near], desc[:1]]),
        poles2,
        MatchConfig(min_margin=1.0, max_chance=1.0),
    )
    assert loose.margin == pytest.approx(1.2)  # one inlier and one perfect descriptor's bonus
    # two out of step (a sign post and a hydrant) make the place unique
    xy3 = np.concatenate([xy, sign, hydrant])
    poles3 = MapPoles(np.arange(len(xy3)), xy3, np.zeros(len(xy3)), np.concatenate([desc, desc[:2]]))
    det3 = np.concatenate([det, [[3.0, 8.0], [-3.5, -8.5]]])
    desc3 = np.concatenate([desc[near], desc[:2]])
    layout = identify_without_prior(det3, np.zeros(len(det3)), desc3, poles3, MatchConfig(max_chance=1.0))
    assert layout.source == "estimated" and np.hypot(*(_pose(layout)[:2, 3] - true[:2, 3])) < 0.05
    assert layout.margin is not None and layout.margin > 1.25
    # ... by their layout: poles all alike say nothing of a street the map may lack, so no pose by default
    assert identify_without_prior(det3, np.zeros(len(det3)), desc3, poles3).pose is None


def test_a_match_the_other_matches_do_not_bear_out_is_dropped() -> None:
    # five mapped poles around the sensor at the origin; where the fourth stood (a tree, cut down) a new sign
    # stands 1.2 m away, 22 m out, and was taken for it: the pose fitted on all five turned a degree toward it
    xy = np.array([[-4.29, 5.13], [-12.35, -2.29], [5.61, -2.33], [-22.08, -1.26], [15.58, -4.85]])
    poles = MapPoles(np.arange(5), xy, np.zeros(5), np.full((5, 16), np.nan, np.float32))
    rng = np.random.default_rng(3)
    det = xy + rng.normal(0.0, 0.05, xy.shape)
    det[3] = xy[3] + [1.07, 0.53]
    bent = pose_from_xyyaw(0.05, -0.1, 0.0, math.radians(1.0))
    found = Identification(bent, "tracked", np.arange(5), np.full(5, 0.3), 5, 2.0)
    held = hold_out(found, det, np.zeros(5), poles, 0.2, 0.5)
    np.testing.assert_array_equal(held.match, [0, 1, 2, -1, 4])
    assert held.source == "tracked" and held.inliers == 4 and held.margin == 2.0
    assert np.hypot(*_pose(held)[:2, 3]) < 0.1 and abs(yaw_of(_pose(held))) < math.radians(0.3)
    assert np.isnan(held.residual_m[3]) and np.nanmax(held.residual_m) < 0.2
    # the right matches alone, the pose a little off: each is borne out by the others, nothing dropped
    right = Identification(bent, "tracked", np.array([0, 1, 2, -1, 4]), np.full(5, 0.3), 4)
    assert hold_out(right, det, np.zeros(5), poles, 0.2, 0.5) is right
    # two mapped poles leave one to test by: left as they are
    two = Identification(bent, "tracked", np.array([0, -1, -1, 3, -1]), np.full(5, 0.3), 2)
    assert hold_out(two, det, np.zeros(5), poles, 0.2, 0.5) is two
