"""The change policy over passes: a pass proposes, later passes support, contradict or leave unseen; and the
votes' storage and alignment that the service relies on."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from poleimage.change.drift import calibrate
from poleimage.change.evidence import _HEADER, CHANNELS, CylinderGrid, EvidenceConfig, Votes
from poleimage.change.scorer import RegionScorer, VolumeScorer
from poleimage.change.tracker import TrackerConfig, judge_pass, region_verdict, standing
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
