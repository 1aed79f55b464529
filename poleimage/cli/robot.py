"""`poleimage upload` and `calibrate`: the robot's and the operator's side of a running service."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    pass

from poleimage.cli.common import console, errors, fail, out, progress, writable_file, write_json
from poleimage.cli.groups import app


@app.command()
def calibrate(
    server: Annotated[str, typer.Option(help="the service's base URL")] = "http://127.0.0.1:8000",
    key: Annotated[str, typer.Option(envvar="POLEIMAGE_KEY", help="an admin key")] = "",
    false_alarm_rate: Annotated[
        float | None, typer.Option(help="target share of unchanged observations")
    ] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the calibration as JSON")] = None,
) -> None:
    """Calibrate the drift thresholds of a running service from its observations of unchanged poles."""
    from poleimage.client import Client

    if not key:
        fail("an admin key is needed: --key or POLEIMAGE_KEY")
    with errors():
        cal = Client(server, key).calibrate(false_alarm_rate)
    th = cal["thresholds"]
    out.print(
        f"calibration {cal['id']} for {cal['encoder_version']}: threshold {th['overall']:.4f} "
        f"(false-alarm rate {cal['false_alarm_rate']}, {cal['observations']} observations; "
        f"by range {th['by_range']}, {len(th['per_pole'])} poles with their own)"
    )
    write_json(json_out, cal)


@app.command()
def upload(
    folder: Annotated[
        Path,
        typer.Argument(
            help="a session folder (velodyne/NNNNNN.bin, poses.txt, times.txt) or a ROS 1 or ROS 2 bag"
        ),
    ],
    topic: Annotated[str | None, typer.Option(help="a bag's PointCloud2 topic, where it has several")] = None,
    server: Annotated[str, typer.Option(help="the service's base URL")] = "http://127.0.0.1:8000",
    key: Annotated[str, typer.Option(envvar="POLEIMAGE_KEY", help="a robot key")] = "",
    robot: Annotated[str, typer.Option(help="this robot's name")] = "robot",
    session: Annotated[str | None, typer.Option(help="the session's name; default: the folder's")] = None,
    workers: Annotated[int, typer.Option(min=1, max=64, help="uploads in flight")] = 4,
    prior_sigma_m: Annotated[
        float | None,
        typer.Option(
            help="send poses.txt as pose priors with this 1-sigma position error (without it, poses.txt "
            "is not sent: its frame may not be the map's)"
        ),
    ] = None,
    prior_sigma_deg: Annotated[float, typer.Option(help="their 1-sigma heading error")] = 2.0,
    odometry: Annotated[
        bool,
        typer.Option(
            help="send poses.txt (a bag's odometry) as the robot's odometry: only the motion between scans "
            "is read, in any frame; a sparse sensor's poles are then found in windows of scans"
        ),
    ] = False,
    start: Annotated[
        datetime | None, typer.Option(help="when frame 0 was taken (with times.txt: per frame), UTC")
    ] = None,
    journal: Annotated[
        Path | None,
        typer.Option(
            help="where acknowledged scans are recorded; default: $XDG_STATE_HOME/poleimage/uploads "
            "(~/.local/state), one file per folder, robot and session"
        ),
    ] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the report as JSON")] = None,
) -> None:
    """Upload a session folder: several scans in flight, retries with backoff, one Idempotency-Key per scan;
    run it again after an interruption and it sends only what was not acknowledged."""
    import dataclasses

    from poleimage.client import Client
    from poleimage.upload import upload_session

    if not key:
        fail("a robot key is needed: --key or POLEIMAGE_KEY")
    writable_file(json_out, "--json")
    prior = None if prior_sigma_m is None else (prior_sigma_m, prior_sigma_deg)
    if prior is None and folder.is_dir() and (folder / "poses.txt").exists():
        console.print(
            f"{folder}/poses.txt is not sent as pose priors: give --prior-sigma-m to send it (the poses must "
            "be in the map's frame); the service poses the scans by the map alone"
            + ("" if odometry else " (--odometry sends it as the robot's odometry)"),
            highlight=False,
            soft_wrap=True,
        )
    when = None if start is None else (start if start.tzinfo else start.replace(tzinfo=UTC))
    try:
        with errors(), progress("uploading") as tick:
            report = upload_session(
                Client(server, key, timeout_s=120.0),
                folder,
                robot,
                session,
                prior=prior,
                odometry=odometry,
                start=when,
                workers=workers,
                journal=journal,
                progress=tick,
                topic=topic,
            )
    except KeyboardInterrupt:
        fail("interrupted; run the same command again to send the rest")
    for frame, message in sorted(report.failed.items()):
        console.print(f"[yellow]frame {frame} refused:[/yellow] {message}", highlight=False, soft_wrap=True)
    out.print(
        f"{report.sent} sent ({report.replayed} already on the server), {report.skipped} done before, "
        f"{len(report.failed)} refused, of {report.frames}; {report.poles_detected} poles detected, "
        f"{report.poles_identified} identified as mapped poles, {report.poles_candidate} candidates (not "
        f"mapped yet), {report.changes_proposed} changes proposed"
    )
    write_json(json_out, {**dataclasses.asdict(report), "complete": report.complete})
    if report.aborted:
        fail(f"stopped: {report.aborted}; run the same command again to resume")
    if report.failed:
        raise typer.Exit(1)
