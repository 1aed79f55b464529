"""The map on Earth: POLEIMAGE_MAP_ORIGIN, the RFC 7946 GeoJSON and the GeoPackage, read back by GDAL's own
ogrinfo (Debian's gdal-bin, which scripts/setup.sh installs) at the right place."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pyproj import Geod

from app.maps.geo import MapOrigin
from tests.app.conftest import Service, make_service
from tests.conftest import Drive

ORIGIN = "48.137154,11.576124,30"  # Munich, the map's x axis 30 degrees north of east
OGRINFO = shutil.which("ogrinfo")


def test_an_origin_is_parsed_or_refused_with_a_reason() -> None:
    anchor = MapOrigin.parse(ORIGIN)
    assert (anchor.lat, anchor.lon, anchor.heading_deg, anchor.crs) == (48.137154, 11.576124, 30.0, None)
    assert MapOrigin.parse("52.5,13.4").heading_deg == 0.0
    assert MapOrigin.parse("EPSG:25832").crs == "EPSG:25832"
    for bad, why in (
        ("91,10", "latitude"),
        ("48.1", "LAT,LON"),
        ("EPSG:4326", "not a projected CRS"),
        ("EPSG:999999", "not a known EPSG code"),
    ):
        with pytest.raises(ValueError, match=why):
            MapOrigin.parse(bad)


def test_map_metres_land_where_the_origin_says() -> None:
    geod = Geod(ellps="WGS84")
    anchor = MapOrigin.parse(ORIGIN)
    lon, lat = anchor.to_lonlat([0.0, 1000.0, 0.0], [0.0, 0.0, 500.0])
    assert (lon[0], lat[0]) == pytest.approx((11.576124, 48.137154), abs=1e-12)
    # 1000 m along x: 30 degrees north of east, an azimuth of 60 degrees from north
    az, _, dist = geod.inv(lon[0], lat[0], lon[1], lat[1])
    assert dist == pytest.approx(1000.0, abs=1e-3) and az == pytest.approx(60.0, abs=1e-6)
    az, _, dist = geod.inv(lon[0], lat[0], lon[2], lat[2])  # 500 m along y: 120 degrees from east
    assert dist == pytest.approx(500.0, abs=1e-3) and az == pytest.approx(-30.0, abs=1e-6)
    # UTM zone 32: easting 500 km is its central meridian, 9 degrees east
    lon, lat = MapOrigin.parse("EPSG:25832").to_lonlat([500000.0], [5_331_000.0])
    assert lon[0] == pytest.approx(9.0, abs=1e-9) and 48.0 < lat[0] < 48.2


@pytest.fixture
def placed(database_url: str, tmp_path: Path, small_drive: Drive) -> Iterator[Service]:
    """The small town's first poles mapped, with the map frame anchored in Munich."""
    for service in make_service(database_url, tmp_path, map_origin=ORIGIN):
        for i in range(10):
            res = service.upload(small_drive.scan(0, i), small_drive.meta(0, i))
            assert res.status_code == 201, res.text
        assert service.post("/v1/changes/accept", {"kind": "new"}).status_code == 200
        yield service


def _ogrinfo(path: Path) -> str:
    if OGRINFO is None:
        pytest.fail("GDAL's ogrinfo is not installed (scripts/setup.sh installs Debian's gdal-bin)")
    res = subprocess.run([OGRINFO, "-al", "-so", str(path)], capture_output=True, text=True, check=True)
    return res.stdout


def _extent(text: str) -> tuple[float, float, float, float]:
    m = re.search(r"Extent: \(([-\d.]+), ([-\d.]+)\) - \(([-\d.]+), ([-\d.]+)\)", text)
    assert m is not None, text
    return float(m[1]), float(m[2]), float(m[3]), float(m[4])


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_geojson_and_geopackage_read_back_by_gdal_at_the_right_place(placed: Service, tmp_path: Path) -> None:
    poles = placed.get("/v1/map").json()["poles"]
    assert len(poles) >= 3
    lon, lat = MapOrigin.parse(ORIGIN).to_lonlat([p["x"] for p in poles], [p["y"] for p in poles])
    want = (lon.min(), lat.min(), lon.max(), lat.max())

    res = placed.get("/v1/map/geojson")
    assert res.status_code == 200 and res.headers["content-type"] == "application/geo+json"
    geo = res.json()
    assert "crs" not in geo  # RFC 7946: WGS 84 always, no crs member
    by_id = {f["id"]: f for f in geo["features"]}
    for p, a, b in zip(poles, lon, lat, strict=True):
        f = by_id[p["pole_id"]]
        assert f["geometry"]["coordinates"] == pytest.approx([a, b], abs=1e-8)
        assert (f["properties"]["x"], f["properties"]["y"]) == (p["x"], p["y"])  # the map frame kept
    path = tmp_path / "map.geojson"
    path.write_text(json.dumps(geo))
    info = _ogrinfo(path)
    assert f"Feature Count: {len(poles)}" in info and "Point" in info and "WGS 84" in info
    assert _extent(info) == pytest.approx(want, abs=1e-6)

    res = placed.get("/v1/map/gpkg")
    assert res.status_code == 200 and res.content[:16] == b"SQLite format 3\x00"
    gpkg = tmp_path / "map.gpkg"
    gpkg.write_bytes(res.content)
    info = _ogrinfo(gpkg)
    assert "Layer name: poles" in info and f"Feature Count: {len(poles)}" in info
    assert 'ID["EPSG",4326]' in info and "pole_id: Integer" in info
    assert _extent(info) == pytest.approx(want, abs=1e-6)
    # Munich, not metres read as degrees near (0, 0)
    assert np.allclose(_extent(info)[:2], (11.57, 48.13), atol=0.02)
