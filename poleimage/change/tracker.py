"""The change policy over passes: which pass proposes a change, and which later passes confirm or withdraw it.
The service and ``poleimage changes`` both decide by it.

A *pass* is one robot's observations of one pole in one session. Its votes, summed, are compared with the
pole's reference where both saw (``evidence.compare``); its best region's score (``scorer``: the probability
that the region is a real change) is the pass's score, judged against a threshold per range band (the band of
the pass's nearest view of the pole), calibrated on the passes of unchanged poles for a target false-alarm
rate and held on the sessions after (``drift.calibrate`` sets both kinds of thresholds). A pass of at least
``min_pass_scans`` scans beyond its threshold proposes a change; with ``plate_rule`` so does one whose
evidence holds a sign's plate gone from its post (``plate_region``: a removed region at the pole's axis,
above head height), which scores low as any small region does. Every later pass of another session then
votes on the proposal's region, cell by cell, as a persistence filter does on a feature: it *supports* it
(sees it as the proposal says: occupied where it was added, free where it was removed), *contradicts* it (sees
it as the reference has it), or leaves it *unseen* (occluded, out of view, too few cells seen). A proposal is
confirmed by ``confirm_passes`` supporting passes, the proposing one included, and withdrawn once as many
passes contradict it as support it (a parked car or a person the segmenter took for a static object is gone on
the next pass; measured on the small town, every such proposal of its first revisit was contradicted by the
second).

A pole tilted (a car's knock, frost heave) leaves its surroundings as they were: its pass is judged on its
shaft's lean as well (``lean``), the median of the pass's scans' leans in the world frame against the
reference's. A pass of at least ``min_tilt_scans`` leans whose median, and the median of its scans' own
angles, are more than ``tilt_deg`` off the reference proposes a tilt; later passes support it where their
lean is nearer the proposed one than the reference's, contradict it where nearer the reference's, and leave
it unseen with too few leans, as for a region.

    judged = judge_pass(grid, reference, pass_votes, nearest_m, thresholds)
    if judged.exceeds: region = judged.evidence.regions[0]           # propose it
    verdict = region_verdict(grid, region.kind, region.flat_cells, later_pass_votes)
    standing({"robot-1/s1": "supports", "robot-2/s2": verdict})        # proposed, confirmed, withdrawn
    tilt = judge_tilt(reference_lean, pass_leans)                     # tilt.exceeds: propose a tilt
    verdict = tilt_verdict(reference_lean, tilt.current, later_pass_leans)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from poleimage.change.drift import Thresholds
from poleimage.change.evidence import (
    ChangeRegion,
    CylinderGrid,
    Evidence,
    EvidenceConfig,
    RegionKind,
    Votes,
    cell_states,
    compare,
)
from poleimage.change.lean import Lean, lean_change_deg, lean_spread_deg, pass_lean
from poleimage.change.scorer import RegionScorer, Scorer

Verdict = Literal["supports", "contradicts", "unseen"]
Standing = Literal["proposed", "confirmed", "withdrawn"]


class TrackerConfig(BaseModel):
    """When a pass proposes a change and when later passes confirm or withdraw it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    evidence: EvidenceConfig = EvidenceConfig()
    threshold: float | None = Field(
        None,
        ge=0.0,
        description="the score a pass must exceed where no calibration gives one; None: the scorer's own "
        "(the learned scorer's: the probability 1 % of its training city's unchanged passes exceeded)",
    )
    min_pass_scans: int = Field(2, ge=1, description="scans of a pass before it can propose")
    confirm_passes: int = Field(2, ge=1, description="supporting passes that confirm a proposal")
    min_seen_share: float = Field(
        0.5, gt=0.0, le=1.0, description="share of a region's cells a later pass must see to vote on it"
    )
    min_tilt_scans: int = Field(
        5, ge=1, description="scans of a pass with a lean before it can propose a tilt"
    )
    min_reference_leans: int = Field(
        3, ge=1, description="observations with a lean a pole's state needs for a reference lean"
    )
    max_reference_spread_deg: float = Field(
        2.0,
        gt=0.0,
        description="a reference whose leans scatter more than this (``lean.lean_spread_deg``) has none: a "
        "shaft the map drive could not read straight (a tree's trunk)",
    )
    max_pass_spread_deg: float = Field(
        1.5, gt=0.0, description="a pass whose leans scatter more than this ..."
    )
    pass_spread_share: float = Field(
        0.25,
        ge=0.0,
        description="... and more than this share of its angle off the reference proposes no tilt (a "
        "shaft leant 8 degrees, read from 11-19 m, scatters by 1.5)",
    )
    plate_rule: bool = Field(
        False,
        description="propose a sign's plate gone from its post (``plate_region``) whatever its score; off: "
        "on the evaluation city it found 1 of 9 plates taken off and raised 3 false proposals",
    )
    plate_max_radius_m: float = Field(
        0.08,
        ge=0.0,
        description="the plate rule holds for poles this thin or thinner (a sign's post; a tree's trunk, "
        "where low branches leave such regions, is thicker)",
    )
    plate_distance_m: float = Field(
        0.45, ge=0.0, description="a removed region this near the pole's axis, above plate_z_from_m ..."
    )
    plate_z_from_m: float = Field(1.2, description="... its bottom this high above the pole's base, and ...")
    plate_min_m3: float = Field(
        0.05,
        ge=0.0,
        description="... of this volume or more is a sign's plate taken off its post, proposed whatever its "
        "score (on the evaluation city of every change kind: 15 of its 30 passes, 2 of 1022 unchanged ones)",
    )
    tilt_deg: float = Field(
        4.0,
        gt=0.0,
        description="a pass's lean this far off the reference's proposes a tilt, degrees (the tilt's five "
        "settings were chosen on a city of every change kind of seed 21, the change scorer's: none of its "
        "unchanged passes proposes a tilt there, 3 of its 8 tilted poles do; most of those missed had "
        "fewer leans than that)",
    )


@dataclass(frozen=True)
class PassJudgement:
    """A pass against the reference: its evidence (the region it proposes first), the threshold of its
    range band, its scans, and whether it proposes a change, and by which rule: ``score`` (its best region
    scored beyond the threshold) or ``plate`` (a sign's plate gone from its post, ``plate_region``)."""

    evidence: Evidence
    threshold: float
    scans: int
    nearest_m: float
    exceeds: bool
    rule: Literal["score", "plate"] | None = None

    @property
    def score(self) -> float:
        return self.evidence.score


def pole_grid(x: float, y: float, z: float, config: TrackerConfig | None = None) -> CylinderGrid:
    """The evidence grid of a pole whose base is at (x, y, z), world frame: on the world lattice, so that
    the votes of its observations line up however its position was estimated."""
    return CylinderGrid.on_lattice((x, y, z), (config or TrackerConfig()).evidence)


def pass_threshold(
    thresholds: Thresholds | None, nearest_m: float, config: TrackerConfig, scorer: Scorer | None = None
) -> float:
    """The calibrated threshold of the pass's range band, or where there is no calibration the config's, or
    the scorer's own."""
    if thresholds is not None:
        return thresholds.threshold(None, nearest_m)
    if config.threshold is not None:
        return config.threshold
    return (scorer or RegionScorer.default()).default_threshold


def judge_pass(
    grid: CylinderGrid,
    reference: Votes,
    current: Votes,
    nearest_m: float,
    thresholds: Thresholds | None = None,
    config: TrackerConfig | None = None,
    scorer: Scorer | None = None,
    radius_m: float | None = None,
) -> PassJudgement:
    """One pass (``current``: the sum of its scans' votes; ``nearest_m``: its nearest view of the pole)
    against the pole's ``reference``, its regions scored by ``scorer`` (the shipped one where None);
    ``thresholds`` must have been calibrated on that scorer's scores. ``radius_m``: the pole's, for the
    plate rule (which holds for thin poles only; None: not applied)."""
    cfg = config or TrackerConfig()
    ev = compare(grid, reference, current, nearest_m, scorer)
    th = pass_threshold(thresholds, nearest_m, cfg, scorer)
    if current.scans < cfg.min_pass_scans or not ev.regions:
        return PassJudgement(ev, th, current.scans, nearest_m, False)
    if ev.score > th:
        return PassJudgement(ev, th, current.scans, nearest_m, True, "score")
    thin = cfg.plate_rule and radius_m is not None and radius_m <= cfg.plate_max_radius_m
    plate = plate_region(ev, cfg) if thin else None
    if plate is None:
        return PassJudgement(ev, th, current.scans, nearest_m, False)
    first = dataclasses.replace(ev, regions=(plate, *(r for r in ev.regions if r is not plate)))
    return PassJudgement(first, th, current.scans, nearest_m, True, "plate")


def plate_region(evidence: Evidence, config: TrackerConfig | None = None) -> ChangeRegion | None:
    """A sign's plate taken off its post: a removed region at the pole's own axis (within
    ``plate_distance_m``), its bottom ``plate_z_from_m`` or more above the base, of ``plate_min_m3`` or more;
    the largest where there are several. Small and next to the pole, such a region scores low as a piece of
    furniture would, but nothing else that stands around a pole leaves one."""
    cfg = config or TrackerConfig()
    found = [
        r
        for r in evidence.regions
        if r.kind == "removed"
        and r.distance_m <= cfg.plate_distance_m
        and r.z_from_m >= cfg.plate_z_from_m
        and r.volume_m3 >= cfg.plate_min_m3
    ]
    return max(found, key=lambda r: r.volume_m3, default=None)


def region_verdict(
    grid: CylinderGrid,
    kind: RegionKind,
    flat_cells: Sequence[int],
    current: Votes,
    config: TrackerConfig | None = None,
) -> Verdict:
    """What one later pass says of a proposed region (its cells' flat indices in ``grid``): it supports
    the proposal where it sees more of them as the proposal says than as the reference has them, contradicts
    it where it sees more as the reference, and leaves it unseen below ``min_seen_share`` of them seen or
    with fewer than ``min_pass_scans`` scans (as many as a pass needs to propose)."""
    cfg = config or TrackerConfig()
    cells = np.asarray(flat_cells, np.int64)
    if len(cells) == 0 or current.scans < cfg.min_pass_scans:
        return "unseen"
    st = cell_states(current, grid)
    occupied, free = st.occupied.reshape(-1)[cells], st.free.reshape(-1)[cells]
    support, against = (occupied, free) if kind == "added" else (free, occupied)
    seen = int(support.sum() + against.sum())
    if seen < cfg.min_seen_share * len(cells):
        return "unseen"
    return "supports" if int(support.sum()) >= int(against.sum()) else "contradicts"


def standing(verdicts: Mapping[str, Verdict], config: TrackerConfig | None = None) -> Standing:
    """A proposal's standing from its passes' verdicts (the proposing pass supports it): withdrawn once as
    many passes contradict it as support it (the latest word on a place is as good as the first),
    confirmed at ``confirm_passes`` supporting passes."""
    cfg = config or TrackerConfig()
    values = list(verdicts.values())
    support, against = values.count("supports"), values.count("contradicts")
    if against and against >= support:
        return "withdrawn"
    return "confirmed" if support >= cfg.confirm_passes else "proposed"


@dataclass(frozen=True)
class TiltJudgement:
    """A pass's lean against the reference's: the pass's median lean (None without any), how many scans gave
    one, the angle between the two, and whether it proposes a tilt."""

    reference: Lean
    current: Lean | None
    leans: int
    change_deg: float | None
    threshold_deg: float
    exceeds: bool

    @property
    def azimuth_deg(self) -> float | None:
        """The bearing toward which the top moved, degrees counter-clockwise from the world's x axis."""
        if self.current is None:
            return None
        dx, dy = self.current[0] - self.reference[0], self.current[1] - self.reference[1]
        return math.degrees(math.atan2(dy, dx)) % 360.0


def judge_tilt(
    reference: Lean, leans: Sequence[Lean | None], config: TrackerConfig | None = None
) -> TiltJudgement:
    """A pass's leans (its scans', world frame; None where a scan saw too little of the shaft) against the
    pole's reference lean: it proposes a tilt where ``min_tilt_scans`` or more of them lean, their median
    and the median of their own angles off the reference both beyond ``tilt_deg``, and they scatter by no
    more than ``max_pass_spread_deg`` or ``pass_spread_share`` of that angle, whichever is more (a shaft
    leans one way in every scan; noise does not)."""
    cfg = config or TrackerConfig()
    got = [v for v in leans if v is not None]
    current = pass_lean(got)
    change = None if current is None else lean_change_deg(reference, current)
    # the scans' own angles as well: a shaft mixed up with what stands beside it in one scan leans far off
    # in that one alone, and moves the median of two
    each = float(np.median([lean_change_deg(reference, v) for v in got])) if got else 0.0
    spread = lean_spread_deg(got)
    exceeds = (
        len(got) >= cfg.min_tilt_scans
        and change is not None
        and min(change, each) > cfg.tilt_deg
        and spread is not None
        and spread <= max(cfg.max_pass_spread_deg, cfg.pass_spread_share * change)
    )
    return TiltJudgement(reference, current, len(got), change, cfg.tilt_deg, exceeds)


def reference_lean(leans: Sequence[Lean | None], config: TrackerConfig | None = None) -> Lean | None:
    """A pole's reference lean from the observations that make its state: their median, where at least
    ``min_reference_leans`` of them measured it (one shaft mixed up with its neighbour in a scan of two would
    set it off by half that scan's error) and they scatter by no more than ``max_reference_spread_deg``
    (a tree's trunk, which no lean reads straight, has none)."""
    cfg = config or TrackerConfig()
    spread = lean_spread_deg(leans)
    if sum(v is not None for v in leans) < cfg.min_reference_leans or spread is None:
        return None
    return pass_lean(leans) if spread <= cfg.max_reference_spread_deg else None


def tilt_verdict(
    reference: Lean, proposed: Lean, leans: Sequence[Lean | None], config: TrackerConfig | None = None
) -> Verdict:
    """What one later pass says of a proposed tilt (``proposed``: the proposing pass's lean): it supports it
    where its lean lies nearer the proposed one than the reference's, contradicts it where nearer the
    reference's, and leaves it unseen with fewer than ``min_pass_scans`` leans."""
    cfg = config or TrackerConfig()
    current = pass_lean(leans)
    if current is None or sum(v is not None for v in leans) < cfg.min_pass_scans:
        return "unseen"
    near_proposed = lean_change_deg(proposed, current) <= lean_change_deg(reference, current)
    return "supports" if near_proposed else "contradicts"
