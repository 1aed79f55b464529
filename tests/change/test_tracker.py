"""The change policy over passes: a pass proposes, later passes support, contradict or leave unseen; and the
votes' storage and alignment that the service relies on."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from poleimage.change.drift import calibrate
from poleimage.change.evidence import _HEADER, CHANNELS, CylinderGrid, EvidenceConfig, Votes
from poleimage.change.lean import lean_change_deg, lean_spread_deg
from poleimage.change.scorer import RegionScorer, VolumeScorer
from poleimage.change.tracker import (
    TrackerConfig,
    judge_pass,
    judge_tilt,
    reference_lean,
    region_verdict,
    standing,
    tilt_verdict,
)
from poleimage.errors import PoleImageError

GRID = CylinderGrid.around((0.0, 0.0, 0.0))  # 30 x 30 x 18 cells of 0.2 m
BOX = (slice(20, 23), slice(14, 17), slice(2, 5))  # 27 cells, 0.216 m^3, 1 m from the axis


def _seen_free(scans: int = 3) -> Votes:
    """Every cell of the cylinder seen through by each of ``scans`` scans."""
    v = Votes.empty(GRID.shape)
    v.free[GRID.inside] = scans
    v.scans = scans
    return v


def _with_box(scans: int = 3) -> Votes:
    v = _seen_free(scans)
    v.free[BOX] = 0
    v.hits[BOX] = scans
    return v


def test_a_pass_that_adds_a_box_proposes_it_and_one_scan_does_not() -> None:
    # ten scans a side, as a pass by a pole has (three leave the shipped scorer below its threshold)
    judged = judge_pass(GRID, _seen_free(10), _with_box(10), nearest_m=8.0)
    shipped = RegionScorer.default()
    assert judged.exceeds and judged.threshold == shipped.default_threshold  # no calibration: its own
    assert judged.evidence.scorer == shipped.version
    (region,) = judged.evidence.regions
    assert region.kind == "added" and region.cells == 27 and len(region.flat_cells) == 27
    assert judged.score == region.score and 0.0 < judged.score < 1.0  # a probability
    assert not judge_pass(GRID, _seen_free(), _with_box(1), nearest_m=8.0).exceeds  # one scan is no pass
    # the volume scorer, and a threshold set in the config
    by_volume = judge_pass(
        GRID, _seen_free(), _with_box(3), 8.0, config=TrackerConfig(threshold=0.3), scorer=VolumeScorer()
    )
    assert by_volume.score == pytest.approx(27 * 0.008) and by_volume.threshold == 0.3
    assert not by_volume.exceeds
    # nothing changed: no region, no proposal
    same = judge_pass(GRID, _with_box(), _with_box(), nearest_m=8.0)
    assert same.evidence.regions == () and not same.exceeds and same.score == 0.0


def test_the_threshold_of_the_pass_range_band_holds() -> None:
    # calibrated: passes at 0-5 m scored up to 0.3 m^3, passes at 5-10 m nothing
    th = calibrate(np.r_[np.linspace(0, 0.3, 60), np.zeros(60)], np.r_[np.full(60, 3.0), np.full(60, 7.0)])
    vol = VolumeScorer()
    near = judge_pass(GRID, _seen_free(), _with_box(), nearest_m=3.0, thresholds=th, scorer=vol)
    far = judge_pass(GRID, _seen_free(), _with_box(), nearest_m=7.0, thresholds=th, scorer=vol)
    assert near.threshold > near.score and not near.exceeds  # 0.216 m^3 is within the near band's noise
    assert far.threshold == 0.0 and far.exceeds


def test_later_passes_support_contradict_or_leave_a_region_unseen() -> None:
    region = judge_pass(GRID, _seen_free(), _with_box(), nearest_m=8.0).evidence.regions[0]
    cells = region.flat_cells
    assert region_verdict(GRID, "added", cells, _with_box(2)) == "supports"
    assert region_verdict(GRID, "added", cells, _seen_free(2)) == "contradicts"  # the box is gone again
    assert region_verdict(GRID, "added", cells, Votes.empty(GRID.shape)) == "unseen"
    # a removed region: free now supports it, occupied contradicts it
    assert region_verdict(GRID, "removed", cells, _seen_free(2)) == "supports"
    assert region_verdict(GRID, "removed", cells, _with_box(2)) == "contradicts"
    # a pass that saw under half of its cells says nothing
    half = _with_box(2)
    half.hits[20:22] = 0
    assert region_verdict(GRID, "added", cells, half) == "unseen"
    assert region_verdict(GRID, "added", (), _with_box(2)) == "unseen"
    assert region_verdict(GRID, "removed", cells, _with_box(1)) == "unseen"  # one scan is no pass


def test_standing_of_a_proposal_by_its_passes() -> None:
    assert standing({"r/s1": "supports"}) == "proposed"
    assert standing({"r/s1": "supports", "r/s2": "supports"}) == "confirmed"
    assert standing({"r/s1": "supports", "r/s2": "unseen"}) == "proposed"
    assert standing({"r/s1": "supports", "r/s2": "contradicts"}) == "withdrawn"  # gone on the next pass
    assert standing({"r/s1": "supports", "r/s2": "supports", "r/s3": "contradicts"}) == "confirmed"
    assert standing(
        {"r/s1": "supports", "r/s2": "supports", "r/s3": "contradicts", "r/s4": "contradicts"}
    ) == ("withdrawn")
    assert standing({"r/s1": "supports"}, TrackerConfig(confirm_passes=1)) == "confirmed"


def test_votes_survive_storage_with_their_origin() -> None:
    v = _with_box()
    v.foliage[1, 2, 3], v.movable[4, 5, 6], v.doubted[2, 2, 2], v.origin = 7, 9, 2, (3, -4, 5)
    back = Votes.from_bytes(v.to_bytes())
    assert back.origin == (3, -4, 5) and back.scans == 3
    assert CHANNELS == ("hits", "foliage", "free", "movable", "doubted")
    for name in CHANNELS:
        np.testing.assert_array_equal(getattr(back, name), getattr(v, name))
    # votes stored before the doubted count (four counts, the same header) read with none doubted
    header, body = v.to_bytes()[: _HEADER.size], zlib.decompress(v.to_bytes()[_HEADER.size :])
    old = Votes.from_bytes(header + zlib.compress(body[: len(body) * 4 // 5]))
    for name in CHANNELS[:4]:
        np.testing.assert_array_equal(getattr(old, name), getattr(v, name))
    assert not old.doubted.any() and old.scans == 3
    assert len(_seen_free().to_bytes()) < 2_000  # a scan's votes are small: mostly alike
    with pytest.raises(PoleImageError, match="not stored votes"):
        Votes.from_bytes(b"not an archive")
    with pytest.raises(PoleImageError, match="not stored votes"):
        Votes.from_bytes(v.to_bytes()[:-5])  # cut short
    many = _with_box(300)  # counts beyond a byte are kept as they are
    assert Votes.from_bytes(many.to_bytes()).hits[BOX].tolist() == many.hits[BOX].tolist()


def test_grids_on_the_lattice_line_up_votes_of_a_pole_seen_a_little_apart() -> None:
    cfg = EvidenceConfig()
    a = CylinderGrid.on_lattice((10.03, -4.01, 0.52), cfg)
    b = CylinderGrid.on_lattice((10.06, -3.99, 0.49), cfg)
    c = CylinderGrid.on_lattice((10.25, -4.01, 0.52), cfg)  # a cell along x
    assert a.origin == b.origin and c.origin == (a.origin[0] + 1, a.origin[1], a.origin[2])
    np.testing.assert_allclose((a.lower / 0.2) - np.round(a.lower / 0.2), 0.0, atol=1e-9)
    v = Votes.empty(c.shape)
    v.hits[10, 5, 2], v.scans, v.origin = 1, 1, c.origin
    total = Votes.total([v, v.aligned(a.origin)], a)
    # the hit of c's cell 10 is a's cell 11; the same votes aligned twice add up, not shift twice
    assert total.origin == a.origin and total.hits[11, 5, 2] == 2 and total.hits.sum() == 2
    with pytest.raises(PoleImageError, match="align them first"):
        w = Votes.empty(c.shape)
        w.scans, w.origin = 1, a.origin
        w += v


def _lean(deg: float, toward_deg: float = 0.0) -> tuple[float, float]:
    t = math.tan(math.radians(deg))
    return t * math.cos(math.radians(toward_deg)), t * math.sin(math.radians(toward_deg))


def test_a_pass_leaning_beyond_the_tilt_threshold_proposes_a_tilt_and_one_scan_does_not() -> None:
    upright = _lean(0.5, 10.0)
    tilted = [
        _lean(7.0, 120.0),
        _lean(7.4, 118.0),
        None,
        _lean(6.6, 122.0),
        _lean(7.1, 119.0),
        _lean(6.9, 121.0),
    ]
    judged = judge_tilt(upright, tilted)
    assert judged.exceeds and judged.leans == 5 and judged.threshold_deg == 4.0
    assert judged.current == pytest.approx(_lean(7.0, 120.0), abs=0.004)
    assert judged.change_deg == pytest.approx(lean_change_deg(upright, _lean(7.0, 120.0)), abs=0.2)
    assert judged.azimuth_deg == pytest.approx(124.0, abs=2.0)  # the top moved from 10 toward 120
    # four scans are too few; the angle is measured all the same
    assert not judge_tilt(upright, tilted[:5]).exceeds
    one = judge_tilt(upright, tilted[:1])
    assert not one.exceeds and one.leans == 1
    assert one.change_deg == pytest.approx(7.19, abs=0.005)  # 7 and 0.5 degrees, 110 degrees apart
    # a shaft that sways within the threshold, or a pass that never saw the shaft, proposes nothing
    sway = judge_tilt(upright, [_lean(3.0, 200.0), _lean(3.2, 190.0)] * 3)
    assert not sway.exceeds and sway.change_deg is not None and 3.0 < sway.change_deg < 4.0
    blind = judge_tilt(upright, [None, None, None])
    assert not blind.exceeds and blind.current is None and blind.change_deg is None
    assert blind.azimuth_deg is None
    assert judge_tilt(upright, tilted, TrackerConfig(tilt_deg=8.0)).exceeds is False
    assert judge_tilt(upright, tilted[:2], TrackerConfig(min_tilt_scans=2)).exceeds is True


def test_later_passes_support_contradict_or_leave_a_tilt_unseen() -> None:
    reference, proposed = _lean(0.5), _lean(7.0, 90.0)
    assert tilt_verdict(reference, proposed, [_lean(6.5, 95.0), _lean(7.2, 88.0)]) == "supports"
    assert tilt_verdict(reference, proposed, [_lean(0.8), _lean(0.2, 180.0)]) == "contradicts"
    # leaning half way: nearer the proposal than the reference's upright shaft
    assert tilt_verdict(reference, proposed, [_lean(4.5, 90.0), _lean(4.4, 90.0)]) == "supports"
    assert tilt_verdict(reference, proposed, [_lean(3.0, 90.0), _lean(3.0, 90.0)]) == "contradicts"
    assert tilt_verdict(reference, proposed, [_lean(7.0, 90.0), None]) == "unseen"
    assert tilt_verdict(reference, proposed, []) == "unseen"


def _with(cells: tuple[slice, slice, slice], scans: int = 3) -> Votes:
    v = _seen_free(scans)
    v.free[cells] = 0
    v.hits[cells] = scans
    return v


def test_a_sign_plate_gone_from_its_post_is_proposed_whatever_its_score() -> None:
    plate = (slice(14, 17), slice(15, 16), slice(8, 11))  # 9 cells, 0.072 m^3, at the axis, 1.85-2.45 m up
    # 1 m^3: scores never do; a sign's post, 4 cm thick
    rule = TrackerConfig(threshold=1.0, plate_rule=True)
    by_volume = {"config": rule, "scorer": VolumeScorer(), "radius_m": 0.04}
    judged = judge_pass(GRID, _with(plate), _seen_free(), 8.0, **by_volume)  # type: ignore[arg-type]
    assert judged.exceeds and judged.rule == "plate" and judged.score < judged.threshold
    first = judged.evidence.regions[0]
    assert (
        first.kind == "removed" and first.cells == 9 and first.distance_m == pytest.approx(0.1414, abs=1e-4)
    )
    assert (first.z_from_m, first.z_to_m) == pytest.approx((1.85, 2.45))
    # the same gone at knee height, a metre off the axis, or too small: no plate, and nothing proposed
    for cells in (
        (slice(14, 17), slice(15, 16), slice(1, 4)),
        (slice(19, 22), slice(15, 16), slice(8, 11)),
        (slice(14, 16), slice(15, 16), slice(8, 10)),
    ):
        other = judge_pass(GRID, _with(cells), _seen_free(), 8.0, **by_volume)  # type: ignore[arg-type]
        assert len(other.evidence.regions) == 1 and not other.exceeds and other.rule is None
    # at a tree's trunk, or a pole of unknown thickness: low branches leave such regions
    for radius in (0.2, None):
        trunk = {**by_volume, "radius_m": radius}
        assert not judge_pass(GRID, _with(plate), _seen_free(), 8.0, **trunk).exceeds  # type: ignore[arg-type]
    # the rule is off unless asked for
    off = {**by_volume, "config": TrackerConfig(threshold=1.0)}
    assert not judge_pass(GRID, _with(plate), _seen_free(), 8.0, **off).exceeds  # type: ignore[arg-type]
    # added there (a plate hung on the post) is for the score to judge, as any region
    added = judge_pass(GRID, _seen_free(), _with(plate), 8.0, **by_volume)  # type: ignore[arg-type]
    assert not added.exceeds
    # beyond the threshold, the score is the rule, its best region first
    scored = judge_pass(
        GRID, _with(plate), _seen_free(), 8.0, config=TrackerConfig(threshold=0.01), scorer=VolumeScorer()
    )
    assert scored.exceeds and scored.rule == "score"


def test_a_shaft_read_scattered_gives_no_reference_and_a_scattered_pass_no_tilt() -> None:
    straight = [_lean(1.0, 30.0), _lean(1.2, 25.0), _lean(0.8, 35.0), None]
    ref = reference_lean(straight)
    assert ref is not None and lean_spread_deg(straight) == pytest.approx(0.2, abs=0.05)
    assert reference_lean(straight[:2]) is None  # two leans are too few
    # a tree's trunk: leans that scatter by 3 degrees and more
    trunk = [_lean(3.0, 0.0), _lean(3.0, 120.0), _lean(3.0, 240.0), _lean(0.5, 60.0)]
    spread = lean_spread_deg(trunk)
    assert spread is not None and spread > TrackerConfig().max_reference_spread_deg
    assert reference_lean(trunk) is None
    assert reference_lean(trunk, TrackerConfig(max_reference_spread_deg=spread + 0.01)) is not None
    # a pass leaning 7 degrees on the median, its scans every which way: no tilt
    scattered = [_lean(7.0, 90.0), _lean(11.0, 60.0), _lean(4.5, 120.0), _lean(7.0, 90.0), _lean(9.0, 100.0)]
    judged = judge_tilt(ref, scattered)
    assert judged.change_deg is not None and judged.change_deg > judged.threshold_deg
    assert not judged.exceeds
    assert judge_tilt(ref, scattered, TrackerConfig(max_pass_spread_deg=10.0)).exceeds
    assert lean_spread_deg([None]) is None
