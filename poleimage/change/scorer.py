"""How likely a region of change evidence is a real change of the world: a logistic regression over what the
votes say of the region, trained on a simulated city and shipped with the model.

The volume of the largest region alone separates changed from unchanged passes well (ROC AUC 0.90 on the
evaluation city) but finds few changes at 1 % false alarms, because what is left of parked cars, people and
leaves makes regions as large as a bin. What else the votes say tells them apart: a region beside cells the
segmenter called vehicle or person, or one seen by a single scan, or a thin slab a cell wide, is seldom a
real change; a compact region at bench height seen through by many scans of the other side is. Seventeen
such numbers per region (``FEATURES``, the pass's range among them) are computed; a scorer reads those it
names (``TRAINED_FEATURES`` by default), standardised, weighted by a logistic regression fitted on the
regions of a city the segmenter never saw (``poleimage train change-scorer``), and gives each region the
probability that a real change lies within 2 m of it; a pass's score is its best region's.

The share of a region's hits the segmenter doubted (``doubted_share``: bicycles and people it took for
static) is computed and stored with the votes but not read by default: fitted with it, the evaluation city
separated better offline (recall at 5 % false alarms 0.76 against 0.69, at 1 % 0.55 against 0.53) but the
service on it, calibrated at 1 %, found 60 changes against 59 with 4 false ``changed`` against 1
(precision 0.844 against 0.878): no gain where the service works, so the shipped scorer leaves it out.

The segmenter's foliage votes beside a region are not among them: on the simulator they marked new
furniture (which it partly calls foliage) and a fit weighted them +0.50 per SD, but real streets have
foliage everywhere, and a 0.02 m^3 region in a real hedge (kitti00) then scored 0.53, above the default
threshold; without them the evaluation city measured better as well (recall at 1 % false alarms 0.56
against 0.52, offline on the same passes).

A logistic regression rather than a network: a 16-unit MLP measured no better on the evaluation city, and
the regression's weights say what it learnt (``RegionScorer.explain``). ``VolumeScorer`` keeps the volume
as the score, for comparison.

    scorer = RegionScorer.default()
    ev = compare(grid, reference, current, nearest_m, scorer)   # each region's score, the pass's best
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from scipy import ndimage, optimize

from poleimage.errors import PoleImageError

logger = logging.getLogger(__name__)
F64 = npt.NDArray[np.float64]

FEATURES = (
    "log_cells",  # log of the region's cells
    "added",  # 1 added, 0 removed
    "z_from_m",  # its bottom above the pole's base
    "z_to_m",  # its top
    "distance_m",  # of its centre from the pole's axis
    "extent_x_m",  # its extent along world x, y and z
    "extent_y_m",
    "extent_z_m",
    "hit_share",  # the side that holds it: the mean share of hits among its cells' hits and free votes
    "hits_per_scan",  # ... its cells' mean hits per scan of that side
    "free_per_scan",  # the side that saw it free: its cells' mean free votes per scan of that side
    "movable_near_occupied",  # log(1 + vehicle and person votes within 2 cells per scan), the holding side
    "movable_near_free",  # ... the side that saw it free
    "log_scans_occupied",  # log(1 + scans) of the holding side
    "log_scans_free",  # ... and of the other
    "log_nearest_m",  # log(1 + the pass's nearest range to the pole): evidence from afar is noisier
    "doubted_share",  # the holding side's doubted votes per hit of its cells: static returns the segmenter
    # gave a vehicle or a person 0.1 or more (a bicycle or a person it took for static)
)
# what ``poleimage train change-scorer`` fits by default (see the module's text for the doubted share)
TRAINED_FEATURES = tuple(f for f in FEATURES if f != "doubted_share")
NEAR_CELLS = 2
DEFAULT_MODEL = "change_scorer.json"


class ScorerError(PoleImageError):
    """A scorer file that cannot be read, or features that do not fit it."""


class VotesLike(Protocol):
    hits: npt.NDArray[np.uint16]
    free: npt.NDArray[np.uint16]
    movable: npt.NDArray[np.uint16]
    doubted: npt.NDArray[np.uint16]
    scans: int


def region_features(
    cells: npt.NDArray[np.intp],
    added: bool,
    voxel_m: float,
    z_from_m: float,
    z_to_m: float,
    distance_m: float,
    occupied_side: VotesLike,
    free_side: VotesLike,
    nearest_m: float,
) -> F64:
    """The ``FEATURES`` (F,) of a region: its cells (K, 3) grid indices; its kind; the votes of the side
    that holds it (the pass for an added region, the reference for a removed one) and of the side that saw
    it free; the pass's nearest range to the pole, metres."""
    c = np.asarray(cells, np.intp).reshape(-1, 3)
    if len(c) == 0:
        raise ScorerError("a region needs cells")
    idx = tuple(c.T)
    ext = (c.max(axis=0) - c.min(axis=0) + 1) * voxel_m
    hits = occupied_side.hits[idx].astype(np.float64)
    seen = hits + occupied_side.free[idx]
    n_occ, n_free = max(occupied_side.scans, 1), max(free_side.scans, 1)
    # the region and the cells within NEAR_CELLS of it, in its bounding box grown by as much
    shape = np.array(occupied_side.hits.shape)
    lo = np.maximum(c.min(axis=0) - NEAR_CELLS, 0)
    hi = np.minimum(c.max(axis=0) + NEAR_CELLS + 1, shape)
    box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
    mask = np.zeros(tuple(int(v) for v in hi - lo), bool)
    mask[tuple((c - lo).T)] = True
    near = ndimage.binary_dilation(mask, structure=np.ones((3, 3, 3), bool), iterations=NEAR_CELLS)

    def around(counts: npt.NDArray[np.uint16], scans: int) -> float:
        return float(np.log1p(counts[box][near].sum(dtype=np.float64) / scans))

    return np.array(
        [
            np.log(len(c)),
            1.0 if added else 0.0,
            z_from_m,
            z_to_m,
            distance_m,
            *ext,
            float(np.mean(hits / np.maximum(seen, 1.0))),
            float(hits.mean() / n_occ),
            float(free_side.free[idx].mean() / n_free),
            around(occupied_side.movable, n_occ),
            around(free_side.movable, n_free),
            np.log1p(occupied_side.scans),
            np.log1p(free_side.scans),
            np.log1p(nearest_m),
            float(np.mean(occupied_side.doubted[idx] / np.maximum(hits, 1.0))),
        ],
        np.float64,
    )


class Scorer(Protocol):
    """What ``evidence.compare`` needs of a scorer: its name (stored beside every score it gave, so that
    thresholds are never set on one scorer's scores and used on another's), the threshold where no
    calibration gives one, and a score per region from its features and volume."""

    @property
    def version(self) -> str: ...

    @property
    def default_threshold(self) -> float: ...

    def score(self, features: F64, volumes_m3: F64) -> F64: ...


@dataclass(frozen=True)
class VolumeScorer:
    """The region's volume, m^3, as its score (the evidence before the learned scorer)."""

    default_threshold: float = 0.1
    version: str = "volume"

    def score(self, features: F64, volumes_m3: F64) -> F64:
        return np.asarray(volumes_m3, np.float64)


@dataclass(frozen=True, eq=False)
class RegionScorer:
    """A logistic regression over standardised ``features`` (some of ``FEATURES``, in their order): p =
    sigmoid(bias + w . (x - mean) / std), x those columns of the (R, len(FEATURES)) table it is given.
    ``default_threshold``: the probability that 1 % of the training city's unchanged passes exceeded;
    ``trained_on``: what it was fitted on, in words; ``version`` names it by a hash of its numbers."""

    features: tuple[str, ...]
    mean: F64
    std: F64
    weights: F64
    bias: float
    default_threshold: float
    trained_on: str = ""

    @property
    def version(self) -> str:
        h = hashlib.sha256(json.dumps(self._numbers(), sort_keys=True).encode()).hexdigest()[:10]
        return f"region-logreg-{h}"

    def _numbers(self) -> dict[str, Any]:
        return {
            "features": list(self.features),
            "mean": _stored(self.mean).tolist(),
            "std": _stored(self.std).tolist(),
            "weights": _stored(self.weights).tolist(),
            "bias": round(float(self.bias), 8),
        }

    @functools.cached_property
    def _columns(self) -> npt.NDArray[np.intp]:
        return columns_of(self.features)

    def score(self, features: F64, volumes_m3: F64) -> F64:
        x = np.asarray(features, np.float64).reshape(-1, len(FEATURES))[:, self._columns]
        z = (x - self.mean) / self.std
        out: F64 = 1.0 / (1.0 + np.exp(-(self.bias + z @ self.weights)))
        return out

    def explain(self) -> list[tuple[str, float]]:
        """The features by the weight of one standard deviation of each, largest first."""
        return sorted(zip(self.features, self.weights.tolist(), strict=True), key=lambda t: -abs(t[1]))

    @classmethod
    def fit(
        cls,
        x: npt.ArrayLike,
        y: npt.ArrayLike,
        l2: float = 1e-3,
        features: tuple[str, ...] = TRAINED_FEATURES,
        trained_on: str = "",
    ) -> RegionScorer:
        """The regression of labels ``y`` (M,) 0/1 on the ``features`` columns of ``x`` (M, len(FEATURES)),
        an L2 penalty ``l2`` on the weights; ``default_threshold`` left at 0.5 (set it with
        ``with_threshold``)."""
        cols = columns_of(features)
        xs = np.asarray(x, np.float64)
        ys = np.asarray(y, np.float64).reshape(-1)
        if xs.ndim != 2 or xs.shape[1] != len(FEATURES) or len(xs) != len(ys):
            raise ScorerError(
                f"features {xs.shape} and labels {ys.shape} do not fit {len(FEATURES)} features"
            )
        xs = xs[:, cols]
        if not (0 < ys.sum() < len(ys)):
            raise ScorerError("fitting needs regions of both labels")
        mean = xs.mean(axis=0)
        std = xs.std(axis=0)
        std[std < 1e-9] = 1.0
        z = (xs - mean) / std
        n = len(ys)

        def loss(theta: F64) -> tuple[float, F64]:
            w, b = theta[:-1], theta[-1]
            t = z @ w + b
            # log(1 + e^t) - y t, stable both ways
            nll = np.logaddexp(0.0, t) - ys * t
            p = 1.0 / (1.0 + np.exp(-t))
            g = np.concatenate([z.T @ (p - ys) / n + 2 * l2 * w, [float((p - ys).mean())]])
            return float(nll.mean() + l2 * w @ w), g

        res = optimize.minimize(loss, np.zeros(z.shape[1] + 1), jac=True, method="L-BFGS-B")
        if not res.success:
            logger.warning("the change scorer's fit did not converge: %s", res.message)
        # the numbers as stored, so that a threshold set on this scorer's scores holds for the scorer saved
        # and loaded again
        return cls(
            features,
            _stored(mean),
            _stored(std),
            _stored(res.x[:-1]),
            round(float(res.x[-1]), 8),
            0.5,
            trained_on,
        )

    def with_threshold(self, threshold: float) -> RegionScorer:
        return dataclasses.replace(self, default_threshold=float(threshold))

    def to_json(self) -> dict[str, Any]:
        return {
            **self._numbers(),
            "version": self.version,
            "default_threshold": self.default_threshold,
            "trained_on": self.trained_on,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> RegionScorer:
        try:
            feats = tuple(str(f) for f in d["features"])
            mean, std, weights = (np.asarray(d[k], np.float64) for k in ("mean", "std", "weights"))
            bias, threshold = float(d["bias"]), float(d["default_threshold"])
            out = cls(feats, mean, std, weights, bias, threshold, str(d.get("trained_on", "")))
        except (KeyError, TypeError, ValueError) as e:
            raise ScorerError(f"not a change scorer: {e}") from e
        columns_of(feats)
        arrays = (mean, std, weights)
        if any(a.shape != (len(feats),) for a in arrays) or not all(np.isfinite(a).all() for a in arrays):
            raise ScorerError("a change scorer needs one finite mean, std and weight per feature")
        if not (std > 0).all() or not (np.isfinite(bias) and 0.0 <= threshold <= 1.0):
            raise ScorerError(
                "a change scorer needs positive spreads, a finite bias and a threshold in [0, 1]"
            )
        return out

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> RegionScorer:
        try:
            return cls.from_json(json.loads(Path(path).read_text()))
        except (OSError, json.JSONDecodeError) as e:
            raise ScorerError(f"{path}: {e}") from e

    @classmethod
    def default(cls) -> RegionScorer:
        """The scorer shipped in ``poleimage/models`` (read once)."""
        return _shipped()


def _stored(a: F64) -> F64:
    """The numbers as a scorer file keeps them: 8 decimals."""
    return np.array([round(float(v), 8) for v in a], np.float64)


def columns_of(features: tuple[str, ...]) -> npt.NDArray[np.intp]:
    """The columns of ``FEATURES`` a scorer of ``features`` reads; ScorerError unless they are distinct
    names of ``FEATURES`` in its order."""
    if not features or any(f not in FEATURES for f in features):
        raise ScorerError(f"a scorer of features {features}; this version computes {FEATURES}")
    cols = np.array([FEATURES.index(f) for f in features], np.intp)
    if np.any(np.diff(cols) <= 0):
        raise ScorerError(f"a scorer's features {features} must be distinct and in the order of {FEATURES}")
    return cols


@functools.lru_cache(maxsize=1)
def _shipped() -> RegionScorer:
    ref = resources.files("poleimage.models") / DEFAULT_MODEL
    try:
        return RegionScorer.from_json(json.loads(ref.read_text()))
    except (OSError, json.JSONDecodeError) as e:
        raise ScorerError(f"the shipped change scorer {DEFAULT_MODEL}: {e}") from e
