"""README's first map on real data, step by step: the real kitti00 drive uploaded with its poses, its
proposals looked at and accepted as map version 1. Needs ../shared."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from harness.server import LocalServer
from poleimage.cli import app
from poleimage.client import Client


@pytest.fixture
def state_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    return tmp_path / "state"


def test_a_first_map_from_the_real_kitti00_drive(real_data: Path, tmp_path: Path, state_home: Path) -> None:
    drive = real_data / "kitti00"
    gt = np.loadtxt(drive / "poles_gt.csv", delimiter=",", skiprows=1)
    with LocalServer(tmp_path / "server") as srv:
        # step 3: upload the drive, its poses.txt sent as priors (0.5 m, 2 degrees)
        res = CliRunner().invoke(
            app,
            [
                "upload",
                str(drive),
                "--server",
                srv.url,
                "--key",
                srv.keys["robot"],
                "--robot",
                "car-1",
                "--prior-sigma-m",
                "0.5",
                "--workers",
                "1",
            ],
        )
        assert res.exit_code == 0, res.output
        said = " ".join(res.output.split())
        assert "11 sent (0 already on the server), 0 done before, 0 refused, of 11;" in said, said
        assert "94 poles detected, 0 identified as mapped poles, 86 candidates" in said, said
        assert "8 changes proposed" in said, said

        robot, operator = Client(srv.url, srv.keys["robot"]), Client(srv.url, srv.keys["operator"])
        proposed = robot.get("/v1/changes", status="pending", kind="new")["data"]
        assert len(proposed) == 8

        # step 4: look first; every proposal stands where the survey has a pole (the false pole of a wall
        # seen from 22 m that the ground of before 2026-12-24 proposed is no longer detected), and each
        # review page says it was seen from 17.3 m or nearer
        def off_survey(change: dict[str, object]) -> float:
            pole = robot.get(f"/v1/poles/{change['pole_id']}")
            return float(np.hypot(gt[:, 0] - pole["x"], gt[:, 1] - pole["y"]).min())

        off = {int(c["id"]): off_survey(c) for c in proposed}
        assert max(off.values()) < 0.2, off
        seen = [robot.get(f"/v1/changes/{cid}")["candidate"] for cid in off]
        assert all(c["sightings"] >= 5 for c in seen) and max(c["nearest_m"] for c in seen) < 17.5, seen

        # step 5: all of them at once is map version 1
        done = operator.post("/v1/changes/accept", {"kind": "new", "note": "first map"})
        assert done["map_version"] == 1 and sorted(done["accepted"]) == sorted(off)
        first = robot.get("/v1/map")
        assert first["version"] == 1 and first["count"] == 8
        # step 6: the plan view the console draws the map over
        plan = robot.get("/v1/map/plan", level=0)
        assert plan["count"] >= 4 and max(t["scans"] for t in plan["tiles"]) == 11
