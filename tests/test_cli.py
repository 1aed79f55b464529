import json
import re
from pathlib import Path

import pytest
import typer
from PIL import Image
from typer.testing import CliRunner

from poleimage.change.drift import Thresholds
from poleimage.change.scorer import RegionScorer
from poleimage.cli import app

runner = CliRunner()


def test_help_lists_every_command() -> None:
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0
    listed = set(re.findall(r"^│ ([a-z][a-z-]+) ", res.output, re.MULTILINE))
    registered = set(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
    assert {"sim", "preview", "detect", "eval", "bench", "upload", "train"} <= registered
    assert not {"serve", "keys", "settings"} & registered  # the service's own: app/cli.py
    assert listed == registered


def test_sim_tiny_writes_data_set_and_preview(tmp_path: Path) -> None:
    png = tmp_path / "top.png"
    res = runner.invoke(
        app,
        [
            "sim",
            "--out",
            str(tmp_path / "d"),
            "--size",
            "tiny",
            "--seed",
            "2",
            "--preview",
            str(png),
            "--json",
            str(tmp_path / "s.json"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "wrote 30 scans in 3 sessions" in res.output
    assert (tmp_path / "d" / "session_02" / "velodyne" / "000005.bin").exists()
    with Image.open(png) as im:
        assert im.width > 600 and im.height > 600
    res = runner.invoke(app, ["preview", str(tmp_path / "d"), str(tmp_path / "again.png")])
    assert res.exit_code == 0 and (tmp_path / "again.png").stat().st_size > 10_000


def test_sim_into_non_empty_folder_fails_with_message(tmp_path: Path) -> None:
    (tmp_path / "keep.txt").write_text("x")
    res = runner.invoke(app, ["sim", "--out", str(tmp_path), "--size", "tiny"])
    assert res.exit_code == 2
    assert "not empty" in res.output


def test_sim_bad_settings_fail_with_message(tmp_path: Path) -> None:
    res = runner.invoke(app, ["sim", "--out", str(tmp_path / "d"), "--size", "huge"])
    assert res.exit_code == 2 and "--size" in res.output
    res = runner.invoke(app, ["sim", "--out", str(tmp_path / "d"), "--sessions", "0"])
    assert res.exit_code == 2 and "invalid simulator settings" in res.output
    for kinds, says in (("sign_removed,hovercraft", "no such kind: hovercraft"), (",", "no kind given")):
        res = runner.invoke(app, ["sim", "--out", str(tmp_path / "d"), "--change-kinds", kinds])
        assert res.exit_code == 2 and says in res.output and "pole_tilted" in res.output, res.output
    assert not (tmp_path / "d").exists()


def test_sim_draws_the_change_kinds_asked_for(tmp_path: Path) -> None:
    out = tmp_path / "d"
    args = ["sim", "--out", str(out), "--size", "tiny", "--change-kinds", "tree_felled,pole_tilted"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    meta = json.loads((out / "dataset.json").read_text())
    assert meta["config"]["changes"]["kinds"] == ["tree_felled", "pole_tilted"]
    changes = json.loads((out / "changes.json").read_text())
    listed = changes["changes"] if isinstance(changes, dict) else changes
    assert listed and {c["kind"] for c in listed} <= {"tree_felled", "pole_tilted"}


def test_sim_checks_output_paths_before_simulating(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    res = runner.invoke(app, ["sim", "--out", str(tmp_path / "file"), "--size", "tiny"])
    assert res.exit_code == 2 and "is a file" in res.output
    res = runner.invoke(
        app,
        ["sim", "--out", str(tmp_path / "d"), "--size", "tiny", "--preview", str(tmp_path / "no" / "p.png")],
    )
    assert res.exit_code == 2 and "does not exist" in res.output
    assert not (tmp_path / "d").exists()  # refused before any scan was cast


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (
            ["bench", "sim", "--scans", "0"],
            "Invalid value for '--scans': Input should be greater than or equal to 1",
        ),
        (
            ["bench", "sim", "--sensor", "FOO"],
            "Invalid value for '--sensor': Value error, 'FOO' is not one of",
        ),
        (
            ["eval", "realism", "--sim", "x", "--real", "y", "--every", "0"],
            "Invalid value for '--every': Input should be greater than or equal to 1",
        ),
    ],
)
def test_option_ranges_are_checked(args: list[str], says: str) -> None:
    res = runner.invoke(app, args)
    said = " ".join(res.output.replace("│", " ").split())  # the message as one line, out of its box
    assert res.exit_code == 2 and says in said, said


def test_train_segmenter_channels_default_is_the_models() -> None:
    from poleimage.cli.train import _SEGMENTER_CHANNELS
    from poleimage.segmentation.model import SegmenterConfig

    assert SegmenterConfig().channels == _SEGMENTER_CHANNELS


@pytest.mark.parametrize("channels", ["16,a", "16", "0,16", ""])
def test_train_segmenter_refuses_bad_channels(tmp_path: Path, channels: str) -> None:
    out_dir = tmp_path / "run"
    res = runner.invoke(
        app, ["train", "segmenter", "--data", str(tmp_path), "--out", str(out_dir), "--channels", channels]
    )
    assert res.exit_code == 2, res.output
    said = " ".join(res.output.replace("│", " ").split())  # the message as one line, out of its box
    assert "--channels" in said and "two or more positive whole numbers" in said
    assert not out_dir.exists()


def test_eval_realism_missing_folder_fails_with_message(tmp_path: Path) -> None:
    res = runner.invoke(app, ["eval", "realism", "--sim", str(tmp_path / "none"), "--real", str(tmp_path)])
    assert res.exit_code == 2 and "neither a simulated data set" in res.output


def test_detect_and_eval_detection_on_a_tiny_data_set(tmp_path: Path) -> None:
    import json

    assert (
        runner.invoke(app, ["sim", "--out", str(tmp_path / "d"), "--size", "tiny", "--seed", "3"]).exit_code
        == 0
    )
    scan = tmp_path / "d" / "session_00" / "velodyne" / "000000.bin"
    res = runner.invoke(app, ["detect", str(scan), "--json", str(tmp_path / "poles.json")])
    assert res.exit_code == 0, res.output
    poles = json.loads((tmp_path / "poles.json").read_text())[str(scan)]
    # the API's names (DetectionPublic), within the service's range
    assert poles and {"x", "y", "z", "range_m", "height_m", "radius_m", "score", "movable"} <= set(poles[0])
    assert all(p["range_m"] <= 25.0 for p in poles)
    res = runner.invoke(
        app,
        [
            "eval",
            "detection",
            "--data",
            str(tmp_path / "d"),
            "--every",
            "3",
            "--json",
            str(tmp_path / "rep.json"),
        ],
    )
    assert res.exit_code == 0, res.output
    rep = json.loads((tmp_path / "rep.json").read_text())
    from poleimage.sim import load_dataset

    expected = sum(len(range(0, len(s), 3)) for s in load_dataset(tmp_path / "d").sessions)
    assert rep["simulated"] and rep["scans"] == expected and rep["overall"]["gt_poles"] > 0


def test_train_resume_and_eval_retrieval_on_the_small_town(small_dataset, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    import json

    obs = tmp_path / "obs.npz"
    res = runner.invoke(app, ["collect", "--data", str(small_dataset.root), "--out", str(obs)])
    assert res.exit_code == 0, res.output
    run = tmp_path / "run"
    args = ["train", "--obs", str(obs), "--out", str(run), "--epochs", "1", "--batch-tracks", "16"]
    assert runner.invoke(app, args).exit_code == 0
    res = runner.invoke(app, [*args[:-2], "--batch-tracks", "8", "--resume"])
    assert res.exit_code == 2 and "another config" in res.output  # another run's checkpoint
    res = runner.invoke(
        app,
        [*args[:-4], "--epochs", "2", "--batch-tracks", "16", "--resume", "--json", str(tmp_path / "m.json")],
    )
    assert res.exit_code == 0, res.output
    from poleimage.descriptor.encoder import read_checkpoint

    history = read_checkpoint(run / "last.pt")["history"]
    assert [h["epoch"] for h in history] == [1, 2]  # epoch 1 from the first run, then one more
    out = tmp_path / "r.json"
    res = runner.invoke(
        app,
        [
            "eval",
            "retrieval",
            "--obs",
            str(obs),
            "--model",
            f"mine={run / 'best.pt'}",
            "--no-iris",
            "--protocol",
            "pass",
            "--json",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    rep = json.loads(out.read_text())[0]
    assert rep["protocol"] == "pass" and set(rep["overall"]) == {"mine"}
    assert 0.0 <= rep["overall"]["mine"]["recall@1"] <= rep["overall"]["mine"]["recall@10"] <= 1.0
    png = tmp_path / "images.png"
    res = runner.invoke(app, ["show-images", "--obs", str(obs), "--out", str(png), "--poles", "2"])
    assert res.exit_code == 0, res.output
    with Image.open(png) as im:
        assert im.width > 1000 and im.height > 200
    res = runner.invoke(app, ["eval", "retrieval", "--obs", str(obs), "--protocol", "sideways"])
    assert res.exit_code == 2 and "--protocol" in res.output


@pytest.mark.slow
def test_changes_compares_two_drives_of_the_small_town(small_dataset, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "changes.json"
    s0, s1 = (small_dataset.sessions[k].root for k in (0, 1))
    res = runner.invoke(app, ["changes", str(s0), str(s1), "--json", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    # measured on this town: 39 poles mapped, all real (41 before detections the segmenter calls people or
    # vehicles were left out: 2 real poles lost sightings to it), 18 seen again by session 1. No proposal at
    # the shipped scorer's own threshold (region-logreg-863deaea50); the volume's 0.1 m^3 made 3, none of
    # them at a change of session 1: what the change evidence finds on the small town is
    # test_end_to_end.py's to measure, this is the command's test
    assert doc["poles_mapped"] >= 39 and doc["poles_compared"] >= 15
    assert doc["changes"] == []
    bad = tmp_path / "cal.json"
    bad.write_text("{}")
    res = runner.invoke(app, ["changes", str(s0), str(s1), "--calibration", str(bad)])
    assert res.exit_code == 2 and "--calibration" in res.output
    # thresholds set on another scorer's scores (the volume's, m^3) are refused, not misread
    shipped = RegionScorer.default()
    low = Thresholds(0.05, 0.01, 100, (0.0, 5.0, 10.0, 20.0), (None, None, None))
    bad.write_text(json.dumps({"thresholds": {"evidence": low.to_json()}}))
    res = runner.invoke(app, ["changes", str(s0), str(s1), "--calibration", str(bad)])
    assert res.exit_code == 2 and "set on volume scores" in res.output
    # the shipped scorer's, as the service's calibration writes them: a low threshold proposes
    bad.write_text(json.dumps({"thresholds": {"evidence": {**low.to_json(), "scorer": shipped.version}}}))
    res = runner.invoke(app, ["changes", str(s0), str(s1), "--calibration", str(bad), "--json", str(out)])
    assert res.exit_code == 0, res.output
    changes = json.loads(out.read_text())["changes"]
    assert 1 <= len(changes) <= 18
    for c in changes:
        assert c["kind"] in ("added", "removed") and 1.0 > c["score"] > c["threshold"] == 0.05
        assert c["region"]["z_max"] > c["region"]["z_min"] and c["region"]["volume_m3"] > 0.0
