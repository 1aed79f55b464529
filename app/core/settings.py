"""Service settings from ``POLEIMAGE_*`` environment variables, read once through ``get_settings()``."""

from __future__ import annotations

import os
import secrets
import time
from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from app.maps.geo import MapOrigin
from poleimage.workers import usable_cores


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="POLEIMAGE_", extra="ignore")

    data_dir: Path = Field(Path("var"), description="where the embedded database and stored files live")
    database_url: str | None = Field(None, description="SQLAlchemy URL; default: SQLite file in data_dir")
    model_path: Path | None = Field(None, description="encoder checkpoint; default: the bundled model")
    segmenter_path: Path | None = Field(
        None, description="segmenter checkpoint; default: the bundled one (poleimage/models/segmenter.pt)"
    )
    migrate_on_start: bool = Field(True, description="run the migrations up to head when the service starts")
    max_upload_bytes: int = Field(
        64 * 1024 * 1024, gt=0, description="largest scan file accepted (413 beyond)"
    )
    max_points: int = Field(4_000_000, gt=0, description="most points a scan may hold")
    min_points: int = Field(1_000, ge=1, description="fewest points a scan must hold")
    torch_threads: int = Field(1, ge=1, description="threads the encoder and the segmenter use per worker")
    pipeline_processes: int = Field(
        -1,
        ge=-1,
        le=64,
        description="processes running the scan pipeline for each web worker; 0: in the web worker itself; "
        "-1: one per CPU core (0 on a single core)",
    )
    new_pole_observations: int = Field(5, ge=1, description="sightings before an unknown pole is proposed")
    removal_misses: int = Field(4, ge=1, description="missed sightings in view before a removal is proposed")
    removal_range_m: float = Field(15.0, gt=0.0, description="a map pole this close should be detected")
    console_secret: str | None = Field(
        None,
        description="signs console sessions (every worker and host must share it); default: a random one "
        "kept in data_dir/console.secret, made on the first start",
    )
    false_alarm_rate: float = Field(0.01, gt=0.0, lt=0.5, description="default target of a calibration")
    change_threshold: float | None = Field(
        None,
        ge=0.0,
        le=1.0,
        description="the change score a pass must exceed until a calibration sets thresholds; default: the "
        "change scorer's own (the score 1 % of its training city's unchanged passes exceeded); lower it to "
        "see more, and more false, proposals on a map too small to calibrate",
    )
    tilt_deg: float | None = Field(
        None,
        gt=0.0,
        lt=45.0,
        description="a pass's lean this far off its pole's reference proposes a tilt, degrees; default: the "
        "change tracker's own (4)",
    )
    window_scans: int = Field(
        3,
        ge=1,
        le=10,
        description="a sparse sensor's (16 lasers or fewer) poles are found in its scan and the session's "
        "scans before it, this many in all, where the upload gives the robot's odometry; 1: every scan alone",
    )

    map_origin: str | None = Field(
        None,
        description='where the map frame lies on Earth, for the GeoJSON and GeoPackage exports: "LAT,LON[,'
        'HEADING_DEG]" (the WGS 84 position of its origin and the bearing of its x axis, degrees '
        'counter-clockwise from east) or "EPSG:CODE" (a projected CRS the map frame is in); none: no export',
    )

    @field_validator("map_origin")
    @classmethod
    def _origin_parses(cls, v: str | None) -> str | None:
        if v is not None and v.strip():
            MapOrigin.parse(v)  # a ValueError says what is wrong, at start-up
            return v
        return None

    @property
    def origin(self) -> MapOrigin | None:
        return None if self.map_origin is None else MapOrigin.parse(self.map_origin)

    @field_validator("database_url", mode="before")
    @classmethod
    def _empty_is_default(cls, v: object) -> object:
        return None if v == "" else v

    @property
    def resolved_pipeline_processes(self) -> int:
        if self.pipeline_processes >= 0:
            return self.pipeline_processes
        cores = usable_cores()
        return cores if cores > 1 else 0

    def resolved_console_secret(self) -> bytes:
        """The console's signing secret: the setting's, else the one kept in ``data_dir/console.secret``
        (made on the first start, readable by the owner only; workers starting together agree on the first
        one written), so that a restart signs nobody out."""
        if self.console_secret:
            return self.console_secret.encode()
        path = self.data_dir / "console.secret"
        self.data_dir.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            pass
        else:
            with os.fdopen(fd, "w") as fh:
                fh.write(secrets.token_hex(32))
                fh.flush()
                os.fsync(fh.fileno())
        for _ in range(50):  # another worker may be writing it this instant
            text = path.read_text().strip()
            if text:
                return text.encode()
            time.sleep(0.01)
        raise RuntimeError(f"{path} is empty: remove it, or set POLEIMAGE_CONSOLE_SECRET")

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'poleimage.db').resolve()}"


@lru_cache
def get_settings() -> Settings:
    return Settings()


def settings_table() -> str:
    """Every setting as a Markdown table (environment variable, default, what it does): README.md holds it
    as made by this, and a test keeps the two the same."""
    rows = ["| variable | default | what |", "|---|---|---|"]
    for name, field in Settings.model_fields.items():
        default = field.default
        shown = "none" if default is None else f"`{default}`"
        what = (field.description or "").replace("|", "\\|")
        rows.append(f"| `POLEIMAGE_{name.upper()}` | {shown} | {what} |")
    return "\n".join(rows)
