"""The change policy over passes: which pass proposes a change, and which later passes confirm or withdraw it.
The service and ``poleimage changes`` both decide by it.

A *pass* is one robot's observations of one pole in one session. Its votes, summed, are compared with the
pole's reference where both saw (``evidence.compare``); its best region's score (``scorer``: the probability
that the region is a real change) is the pass's score, judged against a threshold per range band (the band of
the pass's nearest view of the pole), calibrated on the passes of unchanged poles for a target false-alarm
rate and held on the sessions after (``drift.calibrate`` sets both kinds of thresholds). A pass of at least
``min_pass_scans`` scans beyond its threshold proposes a change. Every later pass of another session then
votes on the proposal's region, cell by cell, as a persistence filter does on a feature: it *supports* it
(sees it as the proposal says: occupied where it was added, free where it was removed), *contradicts* it (sees
it as the reference has it), or leaves it *unseen* (occluded, out of view, too few cells seen). A proposal is
confirmed by ``confirm_passes`` supporting passes, the proposing one included, and withdrawn once as many
passes contradict it as support it (a parked car or a person the segmenter took for a static object is gone on
the next pass; measured on the small town, every such proposal of its first revisit was contradicted by the
second).

    judged = judge_pass(grid, reference, pass_votes, nearest_m, thresholds)
    if judged.exceeds: region = judged.evidence.regions[0]           # propose it
    verdict = region_verdict(grid, region.kind, region.flat_cells, later_pass_votes)
    standing({"robot-1/s1": "supports", "robot-2/s2": verdict})        # proposed, confirmed, withdrawn
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from poleimage.change.drift import Thresholds
from poleimage.change.evidence import (
    CylinderGrid,
    Evidence,
    EvidenceConfig,
    RegionKind,
    Votes,
    cell_states,
    compare,
)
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


@dataclass(frozen=True)
class PassJudgement:
    """A pass against the reference: its evidence, the threshold of its range band, its scans, and whether
    it proposes a change."""

    evidence: Evidence
    threshold: float
    scans: int
    nearest_m: float
    exceeds: bool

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
) -> PassJudgement:
    """One pass (``current``: the sum of its scans' votes; ``nearest_m``: its nearest view of the pole)
    against the pole's ``reference``, its regions scored by ``scorer`` (the shipped one where None);
    ``thresholds`` must have been calibrated on that scorer's scores."""
    cfg = config or TrackerConfig()
    ev = compare(grid, reference, current, nearest_m, scorer)
    th = pass_threshold(thresholds, nearest_m, cfg, scorer)
    exceeds = current.scans >= cfg.min_pass_scans and bool(ev.regions) and ev.score > th
    return PassJudgement(ev, th, current.scans, nearest_m, exceeds)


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
