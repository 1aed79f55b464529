"""The ``poleimage`` command: the science's commands (``poleimage.cli``), the service's own (``app.cli``:
``serve``, ``keys``, ``settings``) and those that drive a running service: ``bench service`` (robots under
load), ``eval service`` (a simulated city end to end) and ``eval crash`` (SIGKILLs during uploads). Built
by copying the science's groups, so that importing this changes nothing of ``poleimage.cli``."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from app import cli as service
from poleimage import cli as science
from poleimage.cli.common import SensorChoice, errors, fail, out, progress, writable_file, write_json


def _group(name: str) -> typer.Typer:
    """A copy of the science's group ``name`` (its commands, not its list), for this command's own."""
    (info,) = [g for g in science.app.registered_groups if g.name == name]
    assert info.typer_instance is not None
    group = copy.copy(info.typer_instance)
    group.registered_commands = list(group.registered_commands)
    return group


eval_app, bench_app = _group("eval"), _group("bench")
app = copy.copy(science.app)
# the science's commands and the service's (serve, settings, keys), the groups that drive a service copied
app.registered_commands = [*science.app.registered_commands, *service.app.registered_commands]
app.registered_groups = [copy.copy(g) for g in science.app.registered_groups] + list(
    service.app.registered_groups
)
for g in app.registered_groups:
    g.typer_instance = {"eval": eval_app, "bench": bench_app}.get(g.name or "", g.typer_instance)


@bench_app.command("service")
def bench_service(
    data: Annotated[
        Path, typer.Option("--data", help="a simulated data set (the map from its first session)")
    ],
    robots: Annotated[int, typer.Option(min=1, max=64, help="robots uploading at once")] = 8,
    seconds: Annotated[float, typer.Option(min=1.0, help="how long they upload")] = 30.0,
    operator: Annotated[bool, typer.Option(help="an operator decides pending proposals meanwhile")] = False,
    server: Annotated[str | None, typer.Option(help="a running service; default: start one")] = None,
    robot_key: Annotated[str, typer.Option(help="with --server: a robot key")] = "",
    operator_key: Annotated[str, typer.Option(help="with --server: an operator key")] = "",
    admin_key: Annotated[str, typer.Option(help="with --server: an admin key")] = "",
    workers: Annotated[int, typer.Option(min=1, max=16, help="without --server: web worker processes")] = 1,
    database_url: Annotated[
        str,
        typer.Option(help="without --server: a PostgreSQL database; default: SQLite, temporary"),
    ] = "",
    map_every: Annotated[
        int, typer.Option(min=1, help="build the map from every k-th scan of session 0")
    ] = 1,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the figures as JSON")] = None,
) -> None:
    """Robots uploading at once against a service: scans per second, latency, errors, and that nothing
    acknowledged is lost. The map is built first from the data set's first session (not timed)."""
    import tempfile

    from harness.load import bench_service as run
    from harness.server import LocalServer
    from poleimage.sim import load_dataset

    writable_file(json_out, "--json")
    with errors():
        ds = load_dataset(data)
        if server is not None:
            if not (robot_key and operator_key and admin_key):
                fail("with --server, give --robot-key, --operator-key and --admin-key")
            keys = {"robot": robot_key, "operator": operator_key, "admin": admin_key}
            with progress("seconds") as tick:
                res = run(server, keys, ds, robots, seconds, operator, map_every=map_every, progress=tick)
        else:
            with (
                tempfile.TemporaryDirectory(prefix="poleimage-load-") as tmp,
                LocalServer(tmp, database_url, workers=workers) as srv,
                progress("seconds") as tick,
            ):
                res = run(
                    srv.url, srv.keys, ds, robots, seconds, operator, map_every=map_every, progress=tick
                )
                res["workers"] = workers
        res["database"] = "postgresql" if database_url else ("sqlite" if server is None else "server's")
    out.print_json(data=res)
    write_json(json_out, res)
    if res["server_errors"] or res["lost"]:
        raise typer.Exit(1)


@eval_app.command("service")
def eval_service(
    data: Annotated[Path, typer.Option(help="a simulated data set with three sessions")],
    server: Annotated[str | None, typer.Option(help="an empty running service; default: start one")] = None,
    robot_key: Annotated[str, typer.Option(help="with --server: a robot key")] = "",
    operator_key: Annotated[str, typer.Option(help="with --server: an operator key")] = "",
    admin_key: Annotated[str, typer.Option(help="with --server: an admin key")] = "",
    every: Annotated[int, typer.Option(min=1, help="upload every k-th scan")] = 1,
    sensor: Annotated[
        SensorChoice | None,
        typer.Option(help="the sensor the uploads name (default: none, the service tells it from the scans)"),
    ] = None,
    map_data: Annotated[
        Path | None,
        typer.Option(help="the map drive from this data set (the same town seen by another sensor)"),
    ] = None,
    odometry: Annotated[
        bool,
        typer.Option(
            help="the uploads give their odometry (the true poses off by 2 cm and 0.1 degrees): a sparse "
            "sensor's poles are then found in windows of scans"
        ),
    ] = False,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the scores as JSON")] = None,
) -> None:
    """The service end to end over HTTP: map drive, first map, calibration, two sessions; scored against the
    simulator's ground truth (identification, pose, change proposals, nuisance)."""
    from harness.service import run_against, summary

    writable_file(json_out, "--json")
    with errors(), progress("uploading") as tick:
        scores = run_against(
            data,
            server,
            (robot_key, operator_key, admin_key),
            every,
            lambda _s, d, t: tick(d, t),
            None if sensor is None else sensor.value,
            map_data,
            odometry,
        )
    for title, rows in summary(scores).items():
        table = Table(title=title)
        table.add_column("")
        table.add_column("figure", justify="right")
        for row in rows:
            table.add_row(*row)
        out.print(table)
    if json_out is None:
        out.print("every figure, the false proposals and the misses: --json OUT")
    write_json(json_out, scores)


@eval_app.command("crash")
def eval_crash(
    folder: Annotated[Path, typer.Argument(help="a session folder (velodyne/, poses.txt) to upload")],
    kills: Annotated[int, typer.Option(min=1, help="how many times the server is SIGKILLed")] = 20,
    robots: Annotated[int, typer.Option(min=1, max=32, help="robots uploading at once")] = 4,
    database_url: Annotated[
        str, typer.Option(help="a PostgreSQL database to run on; default: SQLite in a temporary folder")
    ] = "",
    seed: Annotated[int, typer.Option(help="random seed of the kill times")] = 0,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the report as JSON")] = None,
) -> None:
    """SIGKILL a local server again and again during concurrent uploads; then check that every acknowledged
    scan is stored whole and once, and that the database is sound. Exit code 1 when anything is lost."""
    import dataclasses
    import tempfile

    from harness.faults import crash_run
    from harness.server import LocalServer

    writable_file(json_out, "--json")
    with (
        errors(),
        tempfile.TemporaryDirectory(prefix="poleimage-crash-") as tmp,
        LocalServer(tmp, database_url) as srv,
        progress("kills") as tick,
    ):
        report = crash_run(srv, folder, kills=kills, robots=robots, seed=seed, progress=tick)
    payload = {**dataclasses.asdict(report), "ok": report.ok}
    out.print_json(data=payload)
    write_json(json_out, payload)
    if not report.ok:
        raise typer.Exit(1)


def main() -> None:  # pragma: no cover - the console script
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
