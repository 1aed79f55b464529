"""Sensor profiles: the spinning LiDARs the service knows, from their makers' published specifications.

A profile says what the rest derives from the sensor: the laser elevations (the highest beam decides how
tall a pole must be seen, their spacing how many returns a pole at 20 m gets), the firings per turn, the
range, the noise and dropout the simulator gives its returns, and the usual mounting height. A scan names
its sensor, or ``tell_sensor`` tells it from the scan's elevation histogram; ``check_sensor`` says where a
scan contradicts the profile it names.

Elevations are degrees above the sensor's horizontal plane, highest first; ``columns`` firings per turn at
10 Hz. Where a maker publishes a table (VLP-32C, HDL-64E as KITTI's calibration gives it) the table is
used; the VLS-128's 128 lasers are laid out as its data sheet describes them (0.11 degrees apart about the
horizon, sparser above and below), not laser by laser.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from poleimage.errors import PoleImageError

# the profiles' names, for the settings and the API's schemas (``PROFILES`` below has the same, in order)
SensorName = Literal["HDL-64E", "HDL-32E", "VLP-16", "VLP-32C", "VLS-128", "OS1-64", "OS1-128", "XT32"]


class UnknownSensorError(PoleImageError):
    """A sensor name no profile has."""


@dataclass(frozen=True)
class SensorProfile:
    """One spinning LiDAR model (see the module's docstring for the units)."""

    name: str
    family: str  # "16", "32", "64" or "128" lasers: what the targets and the tables group by
    elevations_deg: tuple[float, ...]
    columns: int
    max_range_m: float
    min_range_m: float
    range_noise_m: float  # 1 sigma
    dropout: float  # share of returns lost at random
    mount_height_m: float = 1.73  # on a car's roof, as KITTI's

    def __post_init__(self) -> None:
        e = np.asarray(self.elevations_deg)
        if len(e) < 2 or np.any(np.diff(e) >= 0):
            raise ValueError(f"{self.name}: elevations must be two or more, strictly highest first")

    @property
    def lasers(self) -> int:
        return len(self.elevations_deg)

    @property
    def top_deg(self) -> float:
        return self.elevations_deg[0]

    @property
    def bottom_deg(self) -> float:
        return self.elevations_deg[-1]

    def spacing_deg(self, low_deg: float, high_deg: float) -> float:
        """The widest gap between neighbouring lasers within [low_deg, high_deg] (the sensor's own gap where
        that band holds fewer than two lasers): what decides how many rings cross a pole there."""
        e = np.asarray(self.elevations_deg)[::-1]
        inside = e[(e >= low_deg) & (e <= high_deg)]
        # the lasers just outside the band close its first and last gap
        below, above = e[e < low_deg], e[e > high_deg]
        edges = np.concatenate([below[-1:], inside, above[:1]])
        return float(np.diff(edges).max())

    def rings_on(self, distance_m: float, low_m: float, high_m: float) -> int:
        """How many lasers cross a vertical line ``distance_m`` away between heights ``low_m`` and ``high_m``
        (metres, relative to the sensor)."""
        lo, hi = np.degrees(np.arctan2([low_m, high_m], distance_m))
        e = np.asarray(self.elevations_deg)
        return int(((e >= lo) & (e <= hi)).sum())


def _uniform(top: float, bottom: float, n: int) -> tuple[float, ...]:
    return tuple(float(e) for e in np.linspace(top, bottom, n))


def _hdl64e() -> tuple[float, ...]:
    # two blocks of 32 lasers, the upper about 1/3 degree apart and the lower about 1/2, +2.0 to -24.9
    # degrees as in KITTI's calibration
    return _uniform(2.0, -8.33, 32) + _uniform(-8.87, -24.9, 32)


# VLP-32C user manual, the laser table (degrees), sorted
_VLP32C = (
    15.0, 10.333, 7.0, 4.667, 3.333, 2.333, 1.667, 1.333, 1.0, 0.667, 0.333, 0.0, -0.333, -0.667, -1.0,
    -1.333, -1.667, -2.0, -2.333, -2.667, -3.0, -3.333, -3.667, -4.0, -4.667, -5.333, -6.148, -7.254,
    -8.843, -11.31, -15.639, -25.0,
)  # fmt: skip


def _vls128() -> tuple[float, ...]:
    # +15 to -25 degrees; 0.11 degrees apart from +2.0 to -6.0 (the band where the road ahead and its
    # furniture lie), the rest spread evenly above (7) and below (48)
    dense = _uniform(2.0, -6.0, 73)
    above = _uniform(15.0, 2.0, 8)[:-1]
    below = _uniform(-6.0, -25.0, 49)[1:]
    return above + dense + below


PROFILES: dict[str, SensorProfile] = {
    p.name: p
    for p in (
        # 1 cm of range noise: the roughness of KITTI's walls, roads and cars (at the data sheet's 2 cm they
        # came out twice as rough as the real ones; README, "The simulated fleet")
        SensorProfile("HDL-64E", "64", _hdl64e(), 2083, 120.0, 2.5, 0.01, 0.03),
        SensorProfile("HDL-32E", "32", _uniform(10.67, -30.67, 32), 2170, 100.0, 1.0, 0.02, 0.04),
        SensorProfile("VLP-16", "16", _uniform(15.0, -15.0, 16), 1800, 100.0, 0.5, 0.03, 0.03),
        SensorProfile("VLP-32C", "32", _VLP32C, 1800, 200.0, 0.5, 0.03, 0.03),
        SensorProfile("VLS-128", "128", _vls128(), 1800, 245.0, 1.0, 0.03, 0.03),
        # Ouster OS1: 45 degrees of uniform vertical field, 1024 columns at 10 Hz
        SensorProfile("OS1-64", "64", _uniform(22.5, -22.5, 64), 1024, 120.0, 0.3, 0.02, 0.03),
        SensorProfile("OS1-128", "128", _uniform(22.5, -22.5, 128), 1024, 120.0, 0.3, 0.02, 0.03),
        # Hesai Pandar XT32: 1 degree apart, +15 to -16, 0.18 degrees at 10 Hz
        SensorProfile("XT32", "32", _uniform(15.0, -16.0, 32), 2000, 120.0, 0.05, 0.01, 0.03),
    )
}


DEFAULT_SENSOR = "HDL-64E"  # what settings tuned on KITTI assume where a scan's sensor is not known


def profile(name: str) -> SensorProfile:
    """The profile of ``name``; UnknownSensorError naming the known ones for another."""
    try:
        return PROFILES[name]
    except KeyError:
        raise UnknownSensorError(f"no profile for sensor {name!r}; known: {', '.join(PROFILES)}") from None


def elevations_of(xyz: npt.NDArray[np.floating], stride: int = 7) -> npt.NDArray[np.float32]:
    """Elevations (degrees) of every ``stride``-th return beyond 0.5 m of the sensor. xyz: (N, >=3) sensor
    frame, metres."""
    p = np.asarray(xyz[::stride, :3], dtype=np.float32)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    r = np.sqrt(x * x + y * y + z * z)  # ``np.linalg.norm`` to the bit, at a fifth of its time
    ok = r > 0.5
    out: npt.NDArray[np.float32] = np.degrees(np.arcsin(np.clip(p[ok, 2] / r[ok], -1.0, 1.0)))
    return out


class SensorMismatchError(PoleImageError):
    """A scan that fits no profile, or not the profile it names: ``expected`` and ``found`` say how."""

    def __init__(self, message: str, expected: str, found: str) -> None:
        super().__init__(message)
        self.expected = expected
        self.found = found


# A scan fits a profile when the lowest and highest elevations of its returns lie this close (degrees) to
# the profile's lowest and highest lasers: the lowest laser always reaches the ground near the robot, so the
# low end is sharp; the highest may see only sky (no return) over open ground, so it gets more slack
FIT_LOW_DEG, FIT_HIGH_DEG = 1.5, 3.5
MIN_TELL = 150  # sampled returns needed to tell a sensor (every 7th: about 1,050 returns)
# Of profiles that fit by their ends (VLP-32C and VLS-128 share theirs, so do OS1-64 and OS1-128), the
# scan's rings decide: the one whose lasers the returns lie on and use. ``ring_fit`` below 0.6 of the best
# is another sensor.
CLOSE_FIT = 0.6


@dataclass(frozen=True)
class ScanLayout:
    """What a scan's returns show of its sensor: the 0.1 and 99.9 percentiles of their elevations
    (degrees) and how many returns were sampled."""

    low_deg: float
    high_deg: float
    sampled: int

    def describe(self) -> str:
        return f"returns from {self.high_deg:+.1f} to {self.low_deg:+.1f} degrees"


def layout_of(xyz: npt.NDArray[np.floating]) -> tuple[ScanLayout, npt.NDArray[np.float32]]:
    """The scan's ``ScanLayout`` and the sampled elevations (degrees) it was read from."""
    elev = elevations_of(xyz)
    if len(elev) == 0:
        return ScanLayout(float("nan"), float("nan"), 0), elev
    lo, hi = np.percentile(elev, [0.1, 99.9])
    return ScanLayout(float(lo), float(hi), len(elev)), elev


def ends_fit(p: SensorProfile, layout: ScanLayout, sky: bool = False) -> bool:
    """Whether the scan's lowest and highest returns lie where ``p``'s lowest and highest lasers do; with
    ``sky``, the highest return may lie anywhere below the highest laser (lasers that saw only sky, over
    open ground, return nothing), only not above it."""
    low = abs(layout.low_deg - p.bottom_deg) <= FIT_LOW_DEG
    high = layout.high_deg - p.top_deg
    return low and high <= FIT_HIGH_DEG and (sky or high >= -FIT_HIGH_DEG)


def ring_fit(p: SensorProfile, elev: npt.NDArray[np.floating], layout: ScanLayout | None = None) -> float:
    """How well the sampled elevations lie on ``p``'s lasers, in [0, 1]: the share of returns within a
    third of a laser gap of a laser, times the share of the lasers between the lowest and highest return
    (``layout``'s, when the caller has it from ``layout_of`` of these elevations) that have returns near
    them (a denser layout fits the returns as well, but most of its lasers see none)."""
    e = np.asarray(p.elevations_deg)[::-1]  # ascending
    gaps = np.diff(e)
    half = np.minimum(np.concatenate([gaps[:1], gaps]), np.concatenate([gaps, gaps[-1:]])) / 3
    k = np.clip(np.searchsorted(e, elev), 1, len(e) - 1)
    nearest = np.where(np.abs(elev - e[k - 1]) <= np.abs(elev - e[k]), k - 1, k)
    near = np.abs(elev - e[nearest]) <= half[nearest]
    lo, hi = np.percentile(elev, [0.1, 99.9]) if layout is None else (layout.low_deg, layout.high_deg)
    span = (e >= lo - 0.05) & (e <= hi + 0.05)
    if not span.any():
        return 0.0
    hits = np.bincount(nearest[near], minlength=len(e)) >= 2
    return float(near.mean() * (hits & span).sum() / span.sum())


def tell_sensor(xyz: npt.NDArray[np.floating]) -> str | None:
    """The profile whose lasers the scan's returns come from, or None (too few returns, or no profile fits).

    xyz: (N, >=3) sensor frame, metres.
    """
    return _tell(*layout_of(xyz))


def _tell(layout: ScanLayout, elev: npt.NDArray[np.floating]) -> str | None:
    """``tell_sensor`` on a scan's layout and sampled elevations (``layout_of``)."""
    if layout.sampled < MIN_TELL:
        return None
    # the profiles whose both ends the scan shows; where none, those whose highest lasers may have seen sky
    fitting = [p for p in PROFILES.values() if ends_fit(p, layout)]
    fitting = fitting or [p for p in PROFILES.values() if ends_fit(p, layout, sky=True)]
    if len(fitting) <= 1:
        return fitting[0].name if fitting else None
    return max(fitting, key=lambda p: ring_fit(p, elev, layout)).name


@dataclass(frozen=True)
class SensorReading:
    """What ``read_sensor`` made of a scan's sensor. name: the profile the scan is read as (None: too few
    returns to tell, and none named); told: the profile its rings look like, as ``tell_sensor`` tells it
    (None: too few returns, or no profile fits), which may differ from a named one it does not
    contradict."""

    name: str | None
    told: str | None


def check_sensor(xyz: npt.NDArray[np.floating], name: str | None) -> str | None:
    """The sensor a scan is read as: ``name`` where the scan agrees with its profile, else the one told from
    the scan; None where it has too few returns to tell (a scan of a handful of points). Raises
    UnknownSensorError for a name no profile has, SensorMismatchError for a scan that contradicts the
    profile it names or fits none.

    xyz: (N, >=3) sensor frame, metres.
    """
    return read_sensor(xyz, name).name


def read_sensor(xyz: npt.NDArray[np.floating], name: str | None) -> SensorReading:
    """``check_sensor``, with what the scan was told as besides (``SensorReading``): for a caller that hands
    the reading on, so that the scan's rings are read once (the service checks an upload, then its
    segmenter would tell it again)."""
    named = None if name is None else profile(name)
    layout, elev = layout_of(xyz)
    if layout.sampled < MIN_TELL:
        return SensorReading(name, None)
    told = _tell(layout, elev)
    if named is None:
        if told is None:
            raise SensorMismatchError(
                f"the scan fits no known sensor: {layout.describe()}; known: "
                + "; ".join(f"{p.name} {p.top_deg:+.1f} to {p.bottom_deg:+.1f}" for p in PROFILES.values()),
                "a known sensor",
                layout.describe(),
            )
        return SensorReading(told, told)
    expected = f"{named.name}: lasers from {named.top_deg:+.1f} to {named.bottom_deg:+.1f} degrees"
    if not ends_fit(named, layout, sky=True):
        also = "" if told is None else f" (it looks like {told})"
        raise SensorMismatchError(
            f"the metadata names {expected}, but the scan has {layout.describe()}{also}",
            expected,
            layout.describe(),
        )
    if (
        told is not None
        and told != named.name
        and ring_fit(named, elev, layout) < CLOSE_FIT * ring_fit(profile(told), elev, layout)
    ):
        raise SensorMismatchError(
            f"the metadata names {expected} ({named.lasers} lasers), but the scan's rings are those of "
            f"{told} ({profile(told).lasers} lasers)",
            expected,
            f"the rings of {told}",
        )
    return SensorReading(named.name, told)
