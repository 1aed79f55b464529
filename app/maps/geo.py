"""Where the map lies on Earth: the map frame's origin (``POLEIMAGE_MAP_ORIGIN``), and the map exported in
WGS 84 for GIS (GeoJSON as RFC 7946 has it, longitude and latitude in degrees; a GeoPackage).

An origin is either an anchor, ``"LAT,LON[,HEADING_DEG]"`` (the WGS 84 position of the map frame's origin and
the bearing of its x axis, degrees counter-clockwise from east; 0 when left out: x east, y north), or a
projected CRS the map frame's metres are in, ``"EPSG:25832"``. An anchored frame is put on Earth by an
azimuthal equidistant projection about the anchor (true distances from it, to millimetres over a city).
Without an origin there is no export: metres are never passed off as degrees.
"""

from __future__ import annotations

import math
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError

F64 = npt.NDArray[np.float64]
NO_ORIGIN = (
    'the map has no place on Earth: set POLEIMAGE_MAP_ORIGIN to "LAT,LON[,HEADING_DEG]" (the WGS 84 '
    "position of the map frame's origin and the bearing of its x axis, degrees counter-clockwise from "
    'east) or to "EPSG:CODE" (a projected CRS the map frame is in), and restart; GET /v1/map gives the '
    "poles in the map's own metres"
)
_ANCHOR = re.compile(r"^\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*(?:,\s*([-+0-9.eE]+)\s*)?$")


@dataclass(frozen=True)
class MapOrigin:
    """The map frame on Earth: ``crs`` the frame's own (EPSG) or None for an anchor at ``lat``, ``lon``
    whose x axis points ``heading_deg`` counter-clockwise from east."""

    text: str
    lat: float = 0.0
    lon: float = 0.0
    heading_deg: float = 0.0
    crs: str | None = None

    @classmethod
    def parse(cls, text: str) -> MapOrigin:
        """Read a ``POLEIMAGE_MAP_ORIGIN``; ValueError saying what is wrong."""
        if text.strip().upper().startswith("EPSG:"):
            try:
                crs = CRS.from_user_input(text.strip())
            except CRSError as e:
                raise ValueError(f"{text!r} is not a known EPSG code ({e})") from e
            if not crs.is_projected:
                raise ValueError(f"{text!r} is not a projected CRS (the map frame is in metres)")
            return cls(text.strip(), crs=crs.to_string())
        m = _ANCHOR.match(text)
        if m is None:
            raise ValueError(f'{text!r}: give "LAT,LON[,HEADING_DEG]" in degrees or "EPSG:CODE"')
        lat, lon = float(m[1]), float(m[2])
        heading = float(m[3]) if m[3] is not None else 0.0
        if not (-90.0 < lat < 90.0) or not (-180.0 <= lon <= 180.0) or not math.isfinite(heading):
            raise ValueError(f"{text!r}: latitude in (-90, 90), longitude in [-180, 180], a finite heading")
        return cls(text.strip(), lat, lon, heading)

    def _transformer(self) -> Transformer:
        if self.crs is not None:
            return Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True)
        local = CRS.from_proj4(
            f"+proj=aeqd +lat_0={self.lat!r} +lon_0={self.lon!r} +x_0=0 +y_0=0 +ellps=WGS84 +units=m"
        )
        return Transformer.from_crs(local, "EPSG:4326", always_xy=True)

    def to_lonlat(self, x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[F64, F64]:
        """Map-frame metres to WGS 84 longitude and latitude, degrees."""
        xs, ys = np.asarray(x, np.float64), np.asarray(y, np.float64)
        if self.crs is None:
            h = math.radians(self.heading_deg)
            xs, ys = xs * math.cos(h) - ys * math.sin(h), xs * math.sin(h) + ys * math.cos(h)
        lon, lat = self._transformer().transform(xs, ys)
        return np.asarray(lon, np.float64), np.asarray(lat, np.float64)

    def north_deg(self, x: float = 0.0, y: float = 0.0) -> float:
        """Which way true north lies at map point (x, y): degrees counter-clockwise from the map frame's +x
        (90 where +y is north; an EPSG grid's convergence included)."""
        lon, lat = self.to_lonlat([x, x + 1.0, x], [y, y, y + 1.0])
        jac = np.array([[lon[1] - lon[0], lon[2] - lon[0]], [lat[1] - lat[0], lat[2] - lat[0]]])
        d = np.linalg.solve(jac, [0.0, 1.0])  # the map step that moves along the meridian, north
        return math.degrees(math.atan2(d[1], d[0])) % 360.0


def feature_collection(origin: MapOrigin, poles: list[dict[str, Any]], name: str) -> dict[str, Any]:
    """The map's poles (each with ``x``, ``y``, ``z`` map-frame metres and its other properties) as an RFC
    7946 FeatureCollection: points at [longitude, latitude], the local x, y, z kept in the properties."""
    lon, lat = origin.to_lonlat([p["x"] for p in poles], [p["y"] for p in poles])
    features = [
        {
            "type": "Feature",
            "id": p["pole_id"],
            "geometry": {"type": "Point", "coordinates": [round(float(a), 9), round(float(b), 9)]},
            "properties": {**p, "map_origin": origin.text},
        }
        for p, a, b in zip(poles, lon, lat, strict=True)
    ]
    return {"type": "FeatureCollection", "name": name, "features": features}


def geopackage(origin: MapOrigin, poles: list[dict[str, Any]], layer: str) -> bytes:
    """The map's poles as a GeoPackage (one point layer in WGS 84, through GDAL's own writer), as bytes."""
    import pyogrio.raw

    lon, lat = origin.to_lonlat([p["x"] for p in poles], [p["y"] for p in poles])
    # WKB points: little-endian, type 1, x = longitude, y = latitude
    wkb = np.array(
        [b"\x01\x01\x00\x00\x00" + np.array([a, b], "<f8").tobytes() for a, b in zip(lon, lat, strict=True)],
        dtype=object,
    )
    names = ["pole_id", "state_id", "x", "y", "z", "radius", "since_version", "encoder_version"]
    columns = [
        np.array([p[n] for p in poles], dtype=object if n == "encoder_version" else None) for n in names
    ]
    with tempfile.TemporaryDirectory(prefix="poleimage-gpkg-") as tmp:
        path = Path(tmp) / "map.gpkg"
        pyogrio.raw.write(
            path,
            wkb,
            columns,
            names,
            layer=layer,
            driver="GPKG",
            geometry_type="Point",
            crs="EPSG:4326",
        )
        return path.read_bytes()
