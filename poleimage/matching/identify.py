"""Which known pole is each detected pole, and where is the robot.

With a pose prior, map poles are gated by position around where the prior puts each detection and assigned
one to one (Hungarian) on a cost of position and descriptor distance; the pose is then refined from the
matched poles. Without a prior, each detection's nearest map descriptors propose correspondences, pairs of
them whose pole-to-pole distances agree propose rigid 2-D transforms, and the transform that puts the most
detections onto map poles wins (RANSAC over all hypotheses at once). Identity comes from that geometric
consensus: a pole whose surroundings changed is still recognised by its position among its neighbours.

Frames: detections are in the sensor frame, map poles in the world frame; poses are (4, 4) sensor-to-world.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.special import gammaincc

from poleimage.errors import PoleImageError

logger = logging.getLogger(__name__)
F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]
PoseSource = Literal["prior", "refined", "estimated", "tracked", "none"]


class MatchingError(PoleImageError):
    """Inputs to identification are inconsistent (shapes, poses, uncertainties)."""


class MatchConfig(BaseModel):
    """Identification parameters (metres, degrees)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    gate_m: float = Field(0.8, gt=0.0, description="position gate once the pose is known well")
    refined_gate_m: float = Field(
        0.6,
        gt=0.0,
        description="once two refinements on two or more mapped poles fixed the pose, a detection is a map "
        "pole only this near it: on the town of seed 101 the right matches lay within 0.54 m, a pole the "
        "map lacks taken for the mapped one beside it 0.76 m and more away (README, 'Every common LiDAR')",
    )
    prior_sigmas: float = Field(3.0, gt=0.0, description="the gate also spans this many prior sigmas")
    max_gate_m: float = Field(6.0, gt=0.0, description="widest gate, however loose the prior")
    descriptor_weight: float = Field(
        0.25, ge=0.0, description="cost of a descriptor distance of 1 (unit descriptors: 0..2), in gates"
    )
    top_k: int = Field(25, ge=1, description="map descriptors proposed per detection without a prior")
    min_pair_m: float = Field(2.0, gt=0.0, description="shortest detection pair that proposes a transform")
    inlier_m: float = Field(0.6, gt=0.0, description="a detection this close to a map pole agrees")
    pole_sigma_m: float = Field(0.1, gt=0.0, description="1-sigma error of a detected pole's position")
    min_inliers: int = Field(3, ge=2, description="agreeing detections a pose without prior needs")
    max_hypotheses: int = Field(60_000, ge=1, description="cap on transforms scored per scan")
    pair_tolerance_m: float = Field(0.3, gt=0.0, description="pole pairs this much apart in length agree")
    descriptor_bonus: float = Field(
        0.2, ge=0.0, description="score of a perfect descriptor match, in inliers"
    )
    distinct_m: float = Field(3.0, gt=0.0, description="transforms this far apart are different places")
    verify_top: int = Field(200, ge=1, description="strongest transforms checked for map poles left unseen")
    expect_m: float = Field(18.0, gt=0.0, description="map poles this near the sensor should be detected")
    miss_weight: float = Field(0.5, ge=0.0, description="score lost per map pole near the sensor unseen")
    min_explained: float = Field(
        0.5, ge=0.0, le=1.0, description="share of the detections a pose found without prior must explain"
    )
    min_margin: float = Field(
        1.25,
        ge=0.0,
        description="how far, in inliers (unseen map poles counted), a place found without prior must "
        "score above the best place elsewhere: on the city of seed 7 every wrong global pose scored within "
        "1.05 of another place, and 0.82 of the right ones beyond 1.25 (README, 'No pose rather than a "
        "wrong one')",
    )
    max_chance: float = Field(
        0.05,
        ge=0.0,
        le=1.0,
        description="a place found without prior is taken only where its matched poles' descriptors agree "
        "better than this chance of agreeing as well at a wrong place (``chance_agreement``): on maps that "
        "lack streets whose poles stand as mapped streets' do (the towns of seed 103), the constellation "
        "alone posed scans of seven of the eight sensors 60-100 m off, one HDL-64E's at a chance of 0.06; "
        "the right places of the held-out city of seed 45 lay at 0.07 and below in 99 % of its scans "
        "(README, 'Every common LiDAR')",
    )


@dataclass(frozen=True)
class MapPoles:
    """The map poles considered for one scan: ids (M,), xy (M, 2) world metres, z (M,) base heights,
    descriptors (M, D) float32 unit vectors (NaN rows for poles without a reference descriptor), and which
    are surveyed (M,) (mapped, their positions settled; None: all): only those move a pose prior, since a
    candidate's place is the running mean of a few sightings (issue 15 reported two candidates moving a
    prior of 0.5 m by 1.23 m on real kitti00). ``described`` (M,): how each row's descriptor was made, rows
    of one value alike (the service's: 0 the map's reference, 1 the scan's own sensor's view of the pole;
    None: all alike), so that a descriptor is judged only against those made as it was."""

    ids: I64
    xy: F64
    z: F64
    descriptors: F32
    surveyed: npt.NDArray[np.bool_] | None = None
    described: I64 | None = None

    def __post_init__(self) -> None:
        m = len(self.ids)
        if (
            self.xy.shape != (m, 2)
            or self.z.shape != (m,)
            or self.descriptors.ndim != 2
            or len(self.descriptors) != m
            or (self.surveyed is not None and self.surveyed.shape != (m,))
            or (self.described is not None and self.described.shape != (m,))
        ):
            raise MatchingError(
                "map poles: ids, xy, z, descriptors, surveyed and described disagree in length"
            )

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def empty(cls, dim: int = 128) -> MapPoles:
        return cls(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0), np.zeros((0, dim), np.float32))


@dataclass(frozen=True)
class Identification:
    """The outcome for one scan: ``match[i]`` is the index into the map poles of detection i, or -1."""

    pose: F64 | None
    source: PoseSource
    match: I64
    residual_m: F64  # (N,) distance of each matched detection to its map pole after the final pose; NaN else
    inliers: int
    # without a prior: how far the place found scored above the best place elsewhere (in inliers, its unseen
    # map poles counted; inf where no other place was in the running); None with a prior
    margin: float | None = None

    @property
    def matched(self) -> int:
        return int((self.match >= 0).sum())


def yaw_of(pose: F64) -> float:
    """Heading (radians) of a sensor-to-world pose: the bearing of the sensor's +x axis in the world."""
    return float(np.arctan2(pose[1, 0], pose[0, 0]))


def pose_from_xyyaw(x: float, y: float, z: float, yaw: float) -> F64:
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:3, 3] = (x, y, z)
    return pose


def rigid_2d(src: F64, dst: F64, weights: F64 | None = None) -> tuple[F64, F64]:
    """Least-squares rotation R (2, 2) and translation t (2,) with ``dst ~ src @ R.T + t`` (Kabsch, 2-D)."""
    w = np.ones(len(src)) if weights is None else weights
    w = w / w.sum()
    ms, md = w @ src, w @ dst
    h = ((src - ms) * w[:, None]).T @ (dst - md)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, d]) @ u.T
    return rot, md - ms @ rot.T


def _to_world(pose: F64, det_xy: F64) -> F64:
    out: F64 = det_xy @ pose[:2, :2].T + pose[:2, 3]
    return out


def _descriptor_distance(desc: F32, map_desc: F32) -> F64:
    """(N, M) L2 distances of unit descriptors; map poles without a descriptor get the worst distance, 2."""
    d2 = 2.0 - 2.0 * (desc.astype(np.float64) @ np.nan_to_num(map_desc, nan=0.0).astype(np.float64).T)
    dist = np.sqrt(np.clip(d2, 0.0, 4.0))
    dist[:, np.isnan(map_desc).any(axis=1)] = 2.0
    return dist


# the cost of a pair an assignment may not make: above the sum of any assignment's allowed costs
_FORBIDDEN = 1e6


def assign_within(cost: F64, allowed: npt.NDArray[np.bool_]) -> tuple[I64, I64]:
    """One-to-one pairs (rows, cols) of ``cost`` (N, K) among the ``allowed`` (N, K) ones only: as many as
    can be made, and of those assignments the one of least total cost. A pair not allowed never counts:
    with its own cost a far pair could pull a near one apart (a detection far from every pole taking a near
    detection's pole, so that the near one goes to a neighbour)."""
    if cost.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rows, cols = linear_sum_assignment(np.where(allowed, cost, _FORBIDDEN))
    ok = allowed[rows, cols]
    return rows[ok].astype(np.int64), cols[ok].astype(np.int64)


def _assign(det_world: F64, desc: F32, poles: MapPoles, gate: F64, cfg: MatchConfig) -> tuple[I64, F64]:
    """One-to-one assignment within each detection's gate; returns (match (N,), distance (N,))."""
    n = len(det_world)
    match = np.full(n, -1, np.int64)
    dist = np.full(n, np.nan)
    if n == 0 or len(poles) == 0:
        return match, dist
    tree = cKDTree(poles.xy)
    near = tree.query_ball_point(det_world, r=gate)
    cand = sorted({j for js in near for j in js})
    if not cand:
        return match, dist
    cj = np.array(cand)
    pos = np.linalg.norm(det_world[:, None, :] - poles.xy[cj][None], axis=2)  # (N, C)
    cost = pos / gate[:, None] + cfg.descriptor_weight * _descriptor_distance(desc, poles.descriptors[cj])
    rows, cols = assign_within(cost, pos <= gate[:, None])
    match[rows] = cj[cols]
    dist[rows] = pos[rows, cols]
    return match, dist


def _refine(
    pose: F64,
    det: F64,
    poles: MapPoles,
    match: I64,
    det_z: F64,
    sigma_xy_m: float,
    sigma_yaw_deg: float,
    pole_sigma_m: float,
) -> F64:
    """The pose that best agrees with both the prior and the matched poles: the least-squares fit of the
    detections onto their map poles, fused with the prior by inverse variances (heading first, then the
    position given the heading; z from the poles' bases the same way). An exact prior stays as it is."""
    m = _surveyed(poles, match)
    if not m.any():
        return pose  # only candidates matched: their places are too unsure to move the prior
    src, dst = det[m], poles.xy[match[m]]
    n = len(src)
    yaw0 = yaw_of(pose)
    yaw = yaw0
    spread = float(np.sum((src - src.mean(axis=0)) ** 2))
    if n >= 2 and spread > 1e-6:
        rot, _ = rigid_2d(src, dst)
        yaw_fit = float(np.arctan2(rot[1, 0], rot[0, 0]))
        var_fit = pole_sigma_m**2 / spread
        var_prior = np.radians(sigma_yaw_deg) ** 2
        w = var_prior / (var_prior + var_fit)  # 0 when the prior is exact
        yaw = yaw0 + w * float(np.angle(np.exp(1j * (yaw_fit - yaw0))))
    c, s = np.cos(yaw), np.sin(yaw)
    r2 = np.array([[c, -s], [s, c]])
    t_fit = dst.mean(axis=0) - src.mean(axis=0) @ r2.T
    z_fit = float(np.median(poles.z[match[m]] - det_z[m]))
    var_t = pole_sigma_m**2 / n
    wt = sigma_xy_m**2 / (sigma_xy_m**2 + var_t)
    out = pose.copy()
    dyaw = yaw - yaw0
    turn = np.array([[np.cos(dyaw), -np.sin(dyaw), 0.0], [np.sin(dyaw), np.cos(dyaw), 0.0], [0.0, 0.0, 1.0]])
    out[:3, :3] = turn @ pose[:3, :3]  # the prior's roll and pitch stay
    out[:2, 3] = pose[:2, 3] + wt * (t_fit - pose[:2, 3])
    out[2, 3] = pose[2, 3] + wt * (z_fit - pose[2, 3])
    return out


def hold_out(
    ident: Identification,
    det_xy: F64,
    det_z: F64,
    poles: MapPoles,
    sigma_xy_m: float,
    sigma_yaw_deg: float,
    config: MatchConfig | None = None,
) -> Identification:
    """``ident`` with each of its matches to a mapped pole held out and tested by the others: the pose fitted
    from ``ident.pose`` (this unsure: ``sigma_xy_m``, ``sigma_yaw_deg``) on the other matches alone must put
    the detection within ``gate_m`` of its map pole. The match the others bear out least is dropped where it
    is not, and the rest tested again, while three or more mapped poles are matched (two leave one to test
    by); the pose is then fitted again on those left.

    A wrong match bends the pose it is fitted in toward itself: a VLP-16's new sign 1.2 m from a mapped tree
    that was cut down, 22 m from the sensor, came out 0.58 m from the tree in the pose fitted on it and four
    right matches, within ``refined_gate_m`` (README, "Windows of scans in the service")."""
    cfg = config or MatchConfig()
    if ident.pose is None:
        return ident
    keep = ident.match.copy()
    while int(_surveyed(poles, keep).sum()) >= 3:
        tested = np.flatnonzero(_surveyed(poles, keep))
        off = np.zeros(len(tested))
        for n, k in enumerate(tested):
            others = keep.copy()
            others[k] = -1
            pose = _refine(
                ident.pose, det_xy, poles, others, det_z, sigma_xy_m, sigma_yaw_deg, cfg.pole_sigma_m
            )
            off[n] = np.linalg.norm(_to_world(pose, det_xy[k : k + 1])[0] - poles.xy[keep[k]])
        if off.max() <= cfg.gate_m:
            break
        keep[tested[int(np.argmax(off))]] = -1
    if (keep == ident.match).all():
        return ident
    pose = _refine(ident.pose, det_xy, poles, keep, det_z, sigma_xy_m, sigma_yaw_deg, cfg.pole_sigma_m)
    at = keep >= 0
    dist = np.full(len(keep), np.nan)
    dist[at] = np.linalg.norm(_to_world(pose, det_xy[at]) - poles.xy[keep[at]], axis=1)
    return Identification(pose, ident.source, keep, dist, int(at.sum()), ident.margin)


def _surveyed(poles: MapPoles, match: I64) -> npt.NDArray[np.bool_]:
    """Which detections matched a surveyed map pole."""
    m = match >= 0
    if poles.surveyed is not None and m.any():
        m &= poles.surveyed[np.where(m, match, 0)]
    return m


def identify_with_prior(
    det_xy: F64,
    det_z: F64,
    desc: F32,
    poles: MapPoles,
    prior: F64,
    sigma_xy_m: float = 0.5,
    sigma_yaw_deg: float = 2.0,
    config: MatchConfig | None = None,
) -> Identification:
    """Identify detections (sensor frame, ``det_xy`` (N, 2), ``det_z`` (N,) base heights, ``desc`` (N, D))
    against ``poles`` around the prior pose; the pose is refined when two or more poles agree."""
    cfg = config or MatchConfig()
    _check(det_xy, det_z, desc)
    if sigma_xy_m < 0 or sigma_yaw_deg < 0:
        raise MatchingError("prior uncertainties must be >= 0")
    rng = np.hypot(det_xy[:, 0], det_xy[:, 1])
    gate = np.minimum(
        cfg.gate_m + cfg.prior_sigmas * (sigma_xy_m + rng * np.radians(sigma_yaw_deg)), cfg.max_gate_m
    )
    pose = prior.copy()
    match, dist = _assign(_to_world(pose, det_xy), desc, poles, gate, cfg)
    source: PoseSource = "prior"
    # refine twice: a loose prior first matches by a wide gate, the refined pose then by a tighter one
    sxy, syaw = sigma_xy_m, sigma_yaw_deg
    for _ in range(2):
        anchors = int(_surveyed(poles, match).sum())
        if anchors < 1:
            break  # nothing matched, or candidates only: the prior stays
        pose = _refine(pose, det_xy, poles, match, det_z, sxy, syaw, cfg.pole_sigma_m)
        source = "refined"
        # what the refined pose is still unsure of: the fused uncertainties, roughly
        sxy = float(np.sqrt(1.0 / (1.0 / max(sxy, 1e-9) ** 2 + anchors / cfg.pole_sigma_m**2)))
        syaw = min(syaw, 1.0)
        gate = np.minimum(cfg.gate_m + cfg.prior_sigmas * (sxy + rng * np.radians(syaw)), cfg.max_gate_m)
        match, dist = _assign(_to_world(pose, det_xy), desc, poles, gate, cfg)
    # the pose refined twice on two or more mapped poles: a detection is a map pole only within
    # refined_gate_m of it (a pole the map lacks stands by a mapped one); the pose fitted again from the
    # prior on the matches that leaves
    if source == "refined" and int(_surveyed(poles, match).sum()) >= 2:
        near = np.where(dist <= cfg.refined_gate_m, match, -1)
        if (near != match).any() and int(_surveyed(poles, near).sum()) >= 2:
            pose = _refine(
                prior.copy(), det_xy, poles, near, det_z, sigma_xy_m, sigma_yaw_deg, cfg.pole_sigma_m
            )
            match, dist = _assign(
                _to_world(pose, det_xy), desc, poles, np.minimum(gate, cfg.refined_gate_m), cfg
            )
        else:
            match, dist = near, np.where(near >= 0, dist, np.nan)
    return Identification(pose, source, match, dist, int((match >= 0).sum()))


@dataclass(frozen=True)
class PairIndex:
    """Every pair of map poles closer than ``max_m``, both ways round, sorted by their distance: the
    constellation a scan's detection pairs are looked up in. Build once per map version."""

    a: I64
    b: I64
    d: F64
    max_m: float

    @classmethod
    def build(cls, poles: MapPoles, max_m: float = 40.0) -> PairIndex:
        if len(poles) < 2:
            z = np.zeros(0, np.int64)
            return cls(z, z, np.zeros(0), max_m)
        pairs = cKDTree(poles.xy).query_pairs(max_m, output_type="ndarray").astype(np.int64)
        a = np.concatenate([pairs[:, 0], pairs[:, 1]])
        b = np.concatenate([pairs[:, 1], pairs[:, 0]])
        d = np.linalg.norm(poles.xy[a] - poles.xy[b], axis=1)
        order = np.argsort(d, kind="stable")
        return cls(a[order], b[order], d[order], max_m)

    def near(self, dist: float, tol: float) -> slice:
        lo, hi = np.searchsorted(self.d, [dist - tol, dist + tol])
        return slice(int(lo), int(hi))


def identify_without_prior(
    det_xy: F64,
    det_z: F64,
    desc: F32,
    poles: MapPoles,
    config: MatchConfig | None = None,
    pairs: PairIndex | None = None,
    around: tuple[F64, float, float] | None = None,
    aliases_m: float | None = None,
) -> Identification:
    """Identify detections with no pose. Hypotheses: each detection pair (i, j) against every map pole pair
    (a, b) at the same distance (the constellation), and against the pairs of each detection's nearest map
    descriptors; each gives a rigid 2-D transform. The transform that puts the most detections onto map poles
    wins (descriptor similarity breaks ties) if at least ``min_inliers`` agree and no transform elsewhere
    does as well (aliasing: then nothing is claimed). The pose comes out of it.

    around: optional (pose, radius_m, yaw_deg): only transforms within that distance and heading of a rough
    guess are tried (a robot tracked from its last scans); the source is then "tracked"."""
    cfg = config or MatchConfig()
    _check(det_xy, det_z, desc)
    n = len(det_xy)
    none = Identification(None, "none", np.full(n, -1, np.int64), np.full(n, np.nan), 0)
    if n < cfg.min_inliers or len(poles) < 2:
        return none
    ii, jj = np.triu_indices(n, 1)
    dij = np.linalg.norm(det_xy[ii] - det_xy[jj], axis=1)
    keep = dij >= cfg.min_pair_m
    ii, jj, dij = ii[keep], jj[keep], dij[keep]
    if len(ii) == 0:
        return none
    index = pairs if pairs is not None else PairIndex.build(poles)
    hyp_a, hyp_b, hyp_i, hyp_j = [], [], [], []
    tol = cfg.pair_tolerance_m
    for i, j, d in zip(ii, jj, dij, strict=True):
        if d > index.max_m:
            continue
        sl = index.near(float(d), tol)
        hyp_a.append(index.a[sl])
        hyp_b.append(index.b[sl])
        hyp_i.append(np.full(sl.stop - sl.start, i))
        hyp_j.append(np.full(sl.stop - sl.start, j))
    have: npt.NDArray[np.bool_] = np.asarray(~np.isnan(poles.descriptors).any(axis=1))
    if have.sum() >= 2:
        # the pairs of nearest descriptors, at any distance the pair index does not reach
        usable = np.flatnonzero(have)
        k = min(cfg.top_k, len(usable))
        top = usable[np.argsort(_descriptor_distance(desc, poles.descriptors[usable]), axis=1)[:, :k]]
        far = dij > index.max_m
        if far.any():
            a = np.repeat(top[ii[far]], k, axis=1).reshape(-1)
            b = np.tile(top[jj[far]], (1, k)).reshape(-1)
            pi, pj = np.repeat(ii[far], k * k), np.repeat(jj[far], k * k)
            dab = np.linalg.norm(poles.xy[a] - poles.xy[b], axis=1)
            ok = (np.abs(dab - np.repeat(dij[far], k * k)) < tol) & (a != b)
            hyp_a.append(a[ok])
            hyp_b.append(b[ok])
            hyp_i.append(pi[ok])
            hyp_j.append(pj[ok])
    a, b = np.concatenate(hyp_a), np.concatenate(hyp_b)
    pi, pj = np.concatenate(hyp_i), np.concatenate(hyp_j)
    if len(a) == 0:
        return none
    # the transform of each hypothesis from its two correspondences
    vs = det_xy[pj] - det_xy[pi]
    vd = poles.xy[b] - poles.xy[a]
    yaw = np.arctan2(vd[:, 1], vd[:, 0]) - np.arctan2(vs[:, 1], vs[:, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    src = det_xy[pi]
    tx = poles.xy[a, 0] - (c * src[:, 0] - s * src[:, 1])
    ty = poles.xy[a, 1] - (s * src[:, 0] + c * src[:, 1])
    inside = np.ones(len(a), bool)  # where the answer may lie; the others only compete with it
    if around is not None:
        guess, radius, yaw_tol = around
        dyaw = np.abs(np.angle(np.exp(1j * (yaw - yaw_of(guess)))))
        off = np.hypot(tx - guess[0, 3], ty - guess[1, 3])
        ok = (off <= max(radius, aliases_m or 0.0)) & (dyaw <= np.radians(yaw_tol))
        inside = off[ok] <= radius
        yaw, c, s, tx, ty, a, b, pi, pj = (v[ok] for v in (yaw, c, s, tx, ty, a, b, pi, pj))
        if not inside.any():
            return none
    if len(a) > cfg.max_hypotheses:
        sel = np.random.default_rng(0).choice(len(a), cfg.max_hypotheses, replace=False)
        yaw, c, s, tx, ty, a, b, pi, pj, inside = (v[sel] for v in (yaw, c, s, tx, ty, a, b, pi, pj, inside))
    # score each: how many detections land within inlier_m of a map pole, and how alike their descriptors are
    wx = c[:, None] * det_xy[None, :, 0] - s[:, None] * det_xy[None, :, 1] + tx[:, None]
    wy = s[:, None] * det_xy[None, :, 0] + c[:, None] * det_xy[None, :, 1] + ty[:, None]
    tree = cKDTree(poles.xy)
    d, nearest = tree.query(np.stack([wx.ravel(), wy.ravel()], axis=1), distance_upper_bound=cfg.inlier_m)
    hit = np.isfinite(d).reshape(wx.shape)
    nearest = np.where(hit.ravel(), nearest, 0).reshape(wx.shape)
    sim = np.zeros(hit.shape)
    if have.any():
        cos = desc @ np.nan_to_num(poles.descriptors, nan=0.0).T  # (N, M)
        sim = np.where(hit & have[nearest], cos[np.arange(n)[None, :], nearest], 0.0)  # (H, N)
    score = hit.sum(axis=1) + cfg.descriptor_bonus * sim.sum(axis=1)
    # negative evidence for the strongest hypotheses: map poles near the sensor that no detection explains
    top = np.argsort(-score, kind="stable")[: cfg.verify_top]
    near_lists = tree.query_ball_point(np.stack([tx[top], ty[top]], axis=1), r=cfg.expect_m)
    misses = np.zeros(len(top))
    for k, (h, near) in enumerate(zip(top, near_lists, strict=True)):
        if near:
            dets = np.stack([wx[h], wy[h]], axis=1)
            gap = np.linalg.norm(poles.xy[near][:, None, :] - dets[None], axis=2).min(axis=1)
            misses[k] = float((gap > 2 * cfg.inlier_m).sum())
    final = score[top] - cfg.miss_weight * misses
    order = np.argsort(-final, kind="stable")
    order = order[inside[top[order]]]
    if len(order) == 0:
        return none
    best = int(top[order[0]])
    inliers = int(hit[best].sum())
    if inliers < max(cfg.min_inliers, cfg.min_explained * n) or misses[order[0]] > inliers:
        logger.debug(
            "no pose: best transform explains %d detections, misses %d map poles", inliers, misses[order[0]]
        )
        return none
    # aliasing: a transform elsewhere that explains as many detections, or scores as well with its unseen
    # poles counted, leaves the answer open
    elsewhere = np.hypot(tx - tx[best], ty - ty[best]) > cfg.distinct_m
    if elsewhere.any() and hit[elsewhere].sum(axis=1).max() >= inliers:
        logger.debug("no pose: %d detections agree with two places", inliers)
        return none
    elsewhere_top = elsewhere[top]
    margin = float(final[order[0]] - final[elsewhere_top].max()) if elsewhere_top.any() else float("inf")
    if margin <= cfg.min_margin:
        logger.debug("no pose: another place scores within %.2f (margin %.2f)", cfg.min_margin, margin)
        return none
    z0 = float(np.median(poles.z[[a[best], b[best]]] - det_z[[pi[best], pj[best]]]))
    guess = pose_from_xyyaw(float(tx[best]), float(ty[best]), z0, float(yaw[best]))
    found = identify_with_prior(det_xy, det_z, desc, poles, guess, cfg.inlier_m / cfg.prior_sigmas, 1.0, cfg)
    if found.matched < cfg.min_inliers:
        return none
    if around is None:
        # the constellation alone aliases where the map lacks a street whose poles stand as a mapped one's:
        # the surroundings must say it too
        chance = chance_agreement(desc, poles.descriptors, found.match, poles.described)
        if chance > cfg.max_chance:
            logger.debug("no pose: the matched poles' descriptors agree as well by chance %.2f", chance)
            return none
    source: PoseSource = "estimated" if around is None else "tracked"
    return Identification(found.pose, source, found.match, found.residual_m, found.inliers, margin)


def chance_agreement(desc: F32, map_desc: F32, match: I64, described: I64 | None = None) -> float:
    """How likely descriptors agree as well as the matched ones do by chance: each matched detection's map
    pole ranks among all ``map_desc`` rows (M, D) by cosine similarity, p_i = (rank_i + 1) / M (ties counted
    against it), uniform in (0, 1] where the match is wrong, so -sum(log p_i) over the k matched poles with
    descriptors is a Gamma(k, 1) draw there, and its upper tail is the answer (1.0: nothing to judge by).

    desc: (N, D) unit descriptors of the detections; match: (N,) indices into map_desc, -1 unmatched;
    described: (M,) how each row was made (``MapPoles.described``): a matched pole ranks only among the
    rows made as its own was (a sensor's own view of a pole is nearer its scans than another sensor's
    reference is, wherever it stands), M counting those."""
    usable = np.flatnonzero(~np.isnan(map_desc).any(axis=1))
    judged = np.flatnonzero(match >= 0)
    judged = judged[np.isin(match[judged], usable)]
    if len(judged) == 0 or len(usable) < 2:
        return 1.0
    cos = desc[judged] @ map_desc[usable].T  # (k, M)
    own = cos[np.arange(len(judged)), np.searchsorted(usable, match[judged])]  # (k,)
    if described is None:
        alike = np.ones(cos.shape, bool)
    else:
        kind = described[usable]
        alike = kind[None, :] == described[match[judged]][:, None]  # (k, M)
    rank = ((cos >= own[:, None]) & alike).sum(axis=1)  # itself included: 1 for the most alike
    surprise = float(-np.log(rank / alike.sum(axis=1)).sum())
    return float(gammaincc(len(judged), surprise))


def _check(det_xy: F64, det_z: F64, desc: F32) -> None:
    n = len(det_xy)
    if det_xy.shape != (n, 2) or det_z.shape != (n,) or desc.ndim != 2 or len(desc) != n:
        raise MatchingError(
            f"detections: xy {det_xy.shape}, z {det_z.shape} and descriptors {desc.shape} disagree"
        )
