"""Sensor profiles: their layouts, telling a scan's sensor from its rings, and a scan that contradicts the
sensor it names."""

from __future__ import annotations

from pathlib import Path
from typing import get_args

import numpy as np
import pytest

from poleimage.cli.common import SensorChoice
from poleimage.sensors import (
    PROFILES,
    SensorMismatchError,
    SensorName,
    UnknownSensorError,
    check_sensor,
    layout_of,
    profile,
    ring_fit,
    tell_sensor,
)
from tests.conftest import rings


def test_every_profile_has_its_published_laser_count_and_field_of_view() -> None:
    got = {p.name: (p.lasers, p.top_deg, p.bottom_deg) for p in PROFILES.values()}
    assert got == {
        "HDL-64E": (64, 2.0, -24.9),
        "HDL-32E": (32, 10.67, -30.67),
        "VLP-16": (16, 15.0, -15.0),
        "VLP-32C": (32, 15.0, -25.0),
        "VLS-128": (128, 15.0, -25.0),
        "OS1-64": (64, 22.5, -22.5),
        "OS1-128": (128, 22.5, -22.5),
        "XT32": (32, 15.0, -16.0),
    }
    assert {p.name: p.family for p in PROFILES.values()} == {
        "HDL-64E": "64",
        "HDL-32E": "32",
        "VLP-16": "16",
        "VLP-32C": "32",
        "VLS-128": "128",
        "OS1-64": "64",
        "OS1-128": "128",
        "XT32": "32",
    }
    # the VLS-128's lasers 0.11 degrees apart about the horizon, the VLP-32C's a third of a degree
    assert profile("VLS-128").spacing_deg(-2.0, 1.0) == pytest.approx(8.0 / 72)
    assert profile("VLP-32C").spacing_deg(-2.0, 1.0) == pytest.approx(0.334)  # -1.667 to -1.333


def test_rings_on_a_pole_20_m_away_count_the_lasers_that_cross_it() -> None:
    # a VLP-16 1.73 m up sees a pole 20 m away between 0.3 and 3.5 m above the ground (-1.43 to +1.77 m
    # relative to the sensor: -4.09 to +5.06 degrees) with its lasers at -3, -1, +1, +3 and +5 degrees
    assert profile("VLP-16").rings_on(20.0, -1.43, 1.77) == 5
    assert profile("HDL-64E").rings_on(20.0, -1.43, 1.77) > 15


def test_an_unknown_name_says_which_are_known() -> None:
    with pytest.raises(UnknownSensorError, match="no profile for sensor 'HDL-16'; known: HDL-64E, HDL-32E"):
        profile("HDL-16")


@pytest.mark.parametrize("name", list(PROFILES))
def test_each_sensor_is_told_from_its_rings(name: str) -> None:
    assert tell_sensor(rings(PROFILES[name].elevations_deg)) == name


def test_a_fit_of_rings_reads_the_layouts_span_as_its_own() -> None:
    # telling and checking pass ``layout_of``'s percentiles on, not computing them once a profile
    xyz = rings(PROFILES["VLS-128"].elevations_deg)[:4000]
    layout, elev = layout_of(xyz)
    for p in PROFILES.values():
        assert ring_fit(p, elev, layout) == ring_fit(p, elev)
    assert ring_fit(PROFILES["VLS-128"], elev, layout) > ring_fit(PROFILES["VLP-32C"], elev, layout)


def test_real_kitti_scans_are_told_as_the_hdl_64e_they_came_from(real_data: Path) -> None:
    scans = sorted(real_data.glob("kitti*/velodyne/*.bin"))
    assert len(scans) == 15
    for f in scans:
        xyz = np.fromfile(f, dtype=np.float32).reshape(-1, 4)[:, :3]
        assert tell_sensor(xyz) == "HDL-64E", f
        assert check_sensor(xyz, "HDL-64E") == "HDL-64E"


def test_a_layout_no_profile_has_is_not_told_and_too_few_returns_tell_nothing() -> None:
    assert tell_sensor(rings(tuple(np.linspace(30.0, -10.0, 40)))) is None
    assert tell_sensor(np.zeros((10, 4), np.float32)) is None


def test_a_scan_that_agrees_with_its_named_sensor_is_read_as_it() -> None:
    assert check_sensor(rings(PROFILES["VLP-16"].elevations_deg), "VLP-16") == "VLP-16"
    assert check_sensor(rings(PROFILES["OS1-64"].elevations_deg), None) == "OS1-64"
    # a handful of returns: taken at the metadata's word, or as no sensor
    assert check_sensor(np.zeros((10, 4), np.float32), "VLP-16") == "VLP-16"
    assert check_sensor(np.zeros((10, 4), np.float32), None) is None


def test_lasers_that_saw_only_sky_do_not_hide_the_sensor() -> None:
    # an OS1-64 over open ground: nothing returns from its lasers above +5 degrees
    seen = tuple(e for e in PROFILES["OS1-64"].elevations_deg if e < 5.0)
    assert tell_sensor(rings(seen)) == "OS1-64"
    assert check_sensor(rings(seen), "OS1-64") == "OS1-64"
    # an HDL-64E's field lies within the VLS-128's and starts as low: told by its highest return
    assert tell_sensor(rings(PROFILES["HDL-64E"].elevations_deg)) == "HDL-64E"


def test_a_scan_beyond_its_named_sensor_s_field_is_refused_saying_what_it_holds() -> None:
    with pytest.raises(SensorMismatchError) as e:
        check_sensor(rings(PROFILES["HDL-64E"].elevations_deg), "VLP-16")
    assert str(e.value) == (
        "the metadata names VLP-16: lasers from +15.0 to -15.0 degrees, but the scan has returns from +2.0 "
        "to -24.9 degrees (it looks like HDL-64E)"
    )
    assert (e.value.expected, e.value.found) == (
        "VLP-16: lasers from +15.0 to -15.0 degrees",
        "returns from +2.0 to -24.9 degrees",
    )


def test_a_scan_with_another_sensor_s_rings_in_the_same_field_is_refused() -> None:
    # the VLP-32C and the VLS-128 both span +15 to -25 degrees: their rings tell them apart
    with pytest.raises(SensorMismatchError, match=r"the scan's rings are those of VLS-128 \(128 lasers\)"):
        check_sensor(rings(PROFILES["VLS-128"].elevations_deg), "VLP-32C")


def test_a_scan_of_no_known_sensor_is_refused_listing_the_known_ones() -> None:
    with pytest.raises(SensorMismatchError, match=r"^the scan fits no known sensor: returns from \+30.0 to"):
        check_sensor(rings(tuple(np.linspace(30.0, -10.0, 40))), None)


def test_the_names_the_schemas_and_the_commands_take_are_the_profiles() -> None:
    assert get_args(SensorName) == tuple(PROFILES)
    assert [c.value for c in SensorChoice] == list(PROFILES)
