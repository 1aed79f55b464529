"""Configuration of the simulator: nested pydantic groups, each with the defaults of the standard data set."""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, model_validator

from poleimage.sensors import SensorName

# the kinds of change the simulator makes, in the order they are drawn
ChangeKind = Literal[
    "object_added",
    "object_removed",
    "object_moved",
    "pole_removed",
    "pole_added",
    "sign_removed",
    "sign_replaced",
    "pole_tilted",
    "tree_felled",
    "shelter_added",
    "boundary_built",
]
ALL_CHANGE_KINDS: tuple[ChangeKind, ...] = get_args(ChangeKind)
# the first five are the kinds of the standard data sets (street furniture and poles), drawn in turn; the
# rest what map maintainers care about besides: a sign's plates taken off its post or replaced by a plate
# of another shape, a pole tilted by 5-10 degrees, a tree felled, a bus shelter put up, a fence, wall or
# hedge segment built beside a pole
CHANGE_KINDS, MORE_CHANGE_KINDS = ALL_CHANGE_KINDS[:5], ALL_CHANGE_KINDS[5:]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class CityConfig(_Frozen):
    """The street grid and what stands along it."""

    blocks_x: int = Field(4, ge=1, le=10, description="blocks along x")
    blocks_y: int = Field(4, ge=1, le=10, description="blocks along y")
    block_min_m: float = Field(
        85.0, ge=40.0, le=250.0, description="shortest block side (street axis to axis)"
    )
    block_max_m: float = Field(125.0, ge=40.0, le=250.0, description="longest block side")
    margin_m: float = Field(45.0, ge=20.0, description="built-up ring beyond the outer streets")
    ground_resolution_m: float = Field(2.0, gt=0.2, le=5.0, description="heightfield spacing")
    terrain_amplitude_m: float = Field(2.5, ge=0.0, le=20.0, description="hills: peak height variation")
    furniture_near_pole_p: float = Field(0.45, ge=0.0, le=1.0, description="chance a pole has furniture")
    furniture_every_m: float = Field(14.0, gt=1.0, description="mean spacing of street furniture")
    narrow_street_p: float = Field(
        0.2,
        ge=0.0,
        le=1.0,
        description="share of side streets that are narrow (narrower lanes and sidewalks, half without "
        "parking): facades 3-6 m from the drive, as real residential streets have them",
    )

    @model_validator(mode="after")
    def _check_blocks(self) -> CityConfig:
        if self.block_max_m < self.block_min_m:
            raise ValueError("block_max_m must be >= block_min_m")
        return self


class SessionsConfig(_Frozen):
    """The drives: one per session (a different day)."""

    count: int = Field(3, ge=1, le=20, description="number of sessions")
    route_length_m: float = Field(2400.0, gt=10.0, description="length driven per session")
    map_covers_city: bool = Field(
        True, description="the first session (the map drive) goes on until it has driven every street"
    )
    scan_spacing_m: float = Field(4.0, gt=0.1, le=50.0, description="distance between consecutive scans")
    parked_car_p: tuple[float, float] = Field((0.6, 0.95), description="range of parking-slot occupancy")
    pedestrians_per_km: tuple[float, float] = Field((15.0, 60.0), description="range of pedestrian density")


class ChangesConfig(_Frozen):
    """Real static changes around poles, from the second session on."""

    per_session: int = Field(
        10,
        ge=0,
        le=500,
        description="changes introduced in each later session (fewer where the drives share too few poles)",
    )
    kinds: tuple[ChangeKind, ...] = Field(
        CHANGE_KINDS, min_length=1, description="the kinds of change, drawn in turn (each as often)"
    )


class SensorConfig(_Frozen):
    """The LiDAR; None takes the sensor model's own value."""

    model: SensorName = "HDL-64E"
    mount_height_m: float = Field(1.73, gt=0.3, lt=5.0, description="sensor above the ground")
    range_noise_m: float | None = Field(None, ge=0.0, le=1.0, description="1-sigma range noise")
    dropout: float | None = Field(None, ge=0.0, lt=1.0, description="share of returns lost at random")
    max_range_m: float | None = Field(None, gt=1.0, le=300.0)


class SimConfig(_Frozen):
    """Everything that defines a simulated data set; the same config and seed give the same bytes."""

    seed: int = Field(0, ge=0)
    city: CityConfig = CityConfig()
    sessions: SessionsConfig = SessionsConfig()
    changes: ChangesConfig = ChangesConfig()
    sensor: SensorConfig = SensorConfig()

    @classmethod
    def preset(cls, size: Literal["default", "small", "tiny"], seed: int = 0) -> SimConfig:
        """``default``: the standard city (several km of road, 3 sessions). ``small``: a 2x2-block town with
        short drives, for tests and quick looks. ``tiny``: one block, a few scans per session."""
        if size == "default":
            return cls(seed=seed)
        if size == "small":
            return cls(
                seed=seed,
                city=CityConfig(blocks_x=2, blocks_y=2, block_min_m=70.0, block_max_m=90.0),
                sessions=SessionsConfig(route_length_m=260.0, scan_spacing_m=4.0, map_covers_city=False),
                changes=ChangesConfig(per_session=6),
            )
        return cls(
            seed=seed,
            city=CityConfig(blocks_x=1, blocks_y=1, block_min_m=60.0, block_max_m=60.0, margin_m=30.0),
            sessions=SessionsConfig(route_length_m=60.0, scan_spacing_m=10.0),
            changes=ChangesConfig(per_session=3),
        )
