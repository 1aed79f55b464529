"""`poleimage eval ...` of detection, segmentation, realism and retrieval (`evaluate_change` the change
evidence's); the measurements of the science."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

if TYPE_CHECKING:
    from poleimage.evaluation.retrieval import Method

from poleimage.cli.common import (
    SensorChoice,
    errors,
    fail,
    observations_of,
    out,
    progress,
    writable_file,
    write_json,
)
from poleimage.cli.groups import eval_app


@eval_app.command("realism")
def eval_realism(
    sim_dir: Annotated[Path, typer.Option("--sim", help="a simulated data set (HDL-64E)")],
    real_dirs: Annotated[
        list[Path], typer.Option("--real", help="real KITTI-layout folders with poles_gt.csv")
    ],
    every: Annotated[int, typer.Option(min=1, help="use every k-th simulated scan")] = 3,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the figures as JSON")] = None,
) -> None:
    """Compare simulated scans with real ones: points per scan, ground share, points on a pole at 5-15 m,
    and (scans with labels) the clutter around poles (static fill, movable share, empty surroundings) and
    the texture of foliage and vehicles on the range image (holes, range jumps)."""
    writable_file(json_path, "--json")
    from poleimage.evaluation.realism import dataset_realism, relative_gaps, summarise
    from poleimage.sim import load_dataset

    with errors():
        real = summarise([st for folder in real_dirs for st in dataset_realism(load_dataset(folder))])
        simulated = summarise(dataset_realism(load_dataset(sim_dir), every, skip_kinds=("bollard",)))
    gaps = relative_gaps(simulated, real)
    table = Table(title="simulated vs real HDL-64E scans (medians)")
    for col in ("figure", "simulated", "real", "gap"):
        table.add_column(col, justify="right" if col != "figure" else "left")
    table.add_row("scans", str(simulated.scans), str(real.scans), "")
    table.add_row(
        "points per scan",
        f"{simulated.points_per_scan:.0f}",
        f"{real.points_per_scan:.0f}",
        f"{gaps['points_per_scan']:.1%}",
    )
    table.add_row(
        "ground share",
        f"{simulated.ground_share:.3f}",
        f"{real.ground_share:.3f}",
        f"{gaps['ground_share']:.1%}",
    )
    table.add_row(
        "points on a pole at 5-15 m",
        f"{simulated.points_on_pole_5_15m:.0f}",
        f"{real.points_on_pole_5_15m:.0f}",
        f"{gaps['points_on_pole_5_15m']:.1%}",
    )
    table.add_row("poles at 5-15 m", str(simulated.poles_5_15m), str(real.poles_5_15m), "")
    table.add_row("of them in labelled scans", str(simulated.labelled_poles), str(real.labelled_poles), "")
    for key, name in (
        ("static_fill", "static fill of a pole's 3 m (Pole-Image cells)"),
        ("movable_share", "share of the fill that vehicles and people add"),
        ("empty_share", "poles with nothing static within 3 m"),
        ("foliage_holes", "foliage pixels beside an empty one (range image)"),
        ("foliage_jump", "foliage: median relative range jump to a neighbour"),
        ("vehicle_holes", "vehicle pixels beside an empty one"),
        ("vehicle_jump", "vehicle: median relative range jump to a neighbour"),
        ("static_rough", "static: median roughness (second difference / range)"),
        ("foliage_rough", "foliage: median roughness"),
        ("vehicle_rough", "vehicle: median roughness"),
    ):
        table.add_row(name, f"{getattr(simulated, key):.4f}", f"{getattr(real, key):.4f}", f"{gaps[key]:.1%}")
    out.print(table)
    write_json(json_path, {"simulated": simulated.to_json(), "real": real.to_json(), "relative_gap": gaps})


@eval_app.command("detection")
def eval_detection(
    data: Annotated[Path, typer.Option("--data", help="a simulated data set or a KITTI-layout folder")],
    every: Annotated[int, typer.Option(min=1, help="use every k-th scan")] = 1,
    max_range: Annotated[float, typer.Option(min=1.0, help="score poles within this range, m")] = 20.0,
    match: Annotated[
        float | None, typer.Option(help="match radius, m (default 0.5 simulated, 0.7 real)")
    ] = None,
    sensor: Annotated[
        SensorChoice | None,
        typer.Option(help="read the scans as this sensor's (default: the data set's, else told from each)"),
    ] = None,
    window: Annotated[
        int,
        typer.Option(
            min=1, max=10, help="detect in each scan and the ones before it, moved by the data set's poses"
        ),
    ] = 1,
    pose_noise_m: Annotated[
        float, typer.Option(min=0.0, help="with --window: error put on each pose of it, m (1 sigma)")
    ] = 0.0,
    pose_noise_deg: Annotated[
        float, typer.Option(min=0.0, help="with --window: error put on each pose's heading, deg (1 sigma)")
    ] = 0.0,
    register: Annotated[
        bool, typer.Option(help="with --window: refine its poses by scan-to-scan ICP first")
    ] = False,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the report as JSON")] = None,
) -> None:
    """Score pole detection: precision, recall and axis error, overall, by range and by kind."""
    from poleimage.evaluation.detection import RANGE_KEYS, evaluate_detection
    from poleimage.sim import load_dataset

    writable_file(json_path, "--json")
    with errors(), progress("detecting") as update:
        report = evaluate_detection(
            load_dataset(data),
            every=every,
            max_range_m=max_range,
            match_m=match,
            progress=update,
            sensor=None if sensor is None else sensor.value,
            window=window,
            pose_noise=(pose_noise_m, pose_noise_deg),
            register=register,
        )
    table = Table(
        title=f"pole detection on {data} ({report.scans} scans, windows of {window}, "
        f"match {report.match_m} m, within {report.max_range_m:.0f} m)"
    )
    for col in ("group", "poles", "found", "detections", "precision", "recall", "axis RMSE m"):
        table.add_column(col, justify="right" if col != "group" else "left")
    ranges = [(k, report.by_range[k]) for k in RANGE_KEYS if k in report.by_range]
    for name, t in [("all", report.overall), *ranges]:
        table.add_row(
            name,
            str(t.gt),
            str(t.found),
            str(t.detections),
            f"{t.precision:.3f}",
            f"{t.recall:.3f}",
            f"{t.axis_rmse_m:.3f}",
        )
    for name, t in sorted(report.by_kind.items()):  # detections carry no kind: recall and error only
        table.add_row(name, str(t.gt), str(t.found), "", "", f"{t.recall:.3f}", f"{t.axis_rmse_m:.3f}")
    out.print(table)
    out.print(f"median {report.median_ms:.1f} ms per scan")
    write_json(json_path, report.to_json())


@eval_app.command("segmentation")
def eval_segmentation(
    data: Annotated[
        list[Path],
        typer.Option("--data", help="labelled data set(s): simulated, or KITTI layout with labels/"),
    ],
    model: Annotated[
        Path | None, typer.Option(help="segmenter checkpoint (default: the bundled one)")
    ] = None,
    every: Annotated[int, typer.Option(min=1, help="use every k-th scan")] = 1,
    sensor: Annotated[
        SensorChoice | None, typer.Option(help="the sensor (default: told from each scan)")
    ] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the figures as JSON")] = None,
) -> None:
    """IoU per class of the segmenter against SemanticKITTI labels (the simulator's or real ones)."""
    from poleimage.evaluation.segmentation import evaluate_segmentation
    from poleimage.segmentation import Segmenter
    from poleimage.training.segmenter import labelled_scans

    writable_file(json_path, "--json")
    with errors():
        seg = Segmenter.load(model)
        rep = evaluate_segmentation(
            seg, labelled_scans(data, every), None if sensor is None else sensor.value
        )
    table = Table(title=f"segmentation IoU, {rep.scans} scans ({seg.version})")
    table.add_column("class")
    table.add_column("IoU", justify="right")
    for name, v in rep.iou.items():
        table.add_row(name, f"{v:.3f}")
    out.print(table)
    kt = Table(title="per SemanticKITTI class (IoU counts every false return of its group)")
    for col in ("class", "returns", "labelled right", "IoU"):
        kt.add_column(col, justify="left" if col == "class" else "right")
    for name, (n, rec, v) in rep.per_kitti.items():
        kt.add_row(name, str(n), f"{rec:.3f}", f"{v:.3f}")
    out.print(kt)
    out.print(f"median {rep.ms:.1f} ms per scan (one process); sensors: {rep.sensors}")
    write_json(json_path, {"model": seg.version, **rep.to_json()})


def _methods(models: list[str], iris: bool) -> dict[str, Method]:
    from poleimage.descriptor.encoder import Encoder

    methods: dict[str, Method] = {"IRIS": "iris"} if iris else {}
    for spec in models:
        name, _, path = spec.rpartition("=")
        methods[name or Path(path).stem] = Encoder.load(None if path == "default" else path)
    return methods


@eval_app.command("retrieval")
def eval_retrieval(
    data: Annotated[Path | None, typer.Option("--data", help="data set (poles are tracked first)")] = None,
    obs_path: Annotated[Path | None, typer.Option("--obs", help="observations file (from collect)")] = None,
    model: Annotated[
        list[str] | None, typer.Option(help="NAME=CHECKPOINT, repeatable; 'default' is the bundled model")
    ] = None,
    iris: Annotated[bool, typer.Option(help="include the handcrafted IRIS baseline")] = True,
    protocol: Annotated[list[str] | None, typer.Option(help="scan, scan-pass, pass (repeatable)")] = None,
    db_session: Annotated[int, typer.Option(help="the session that makes the database")] = 0,
    per_pole_bin: Annotated[int, typer.Option(min=1, help="queries per pole, session and range bin")] = 2,
    every: Annotated[int, typer.Option(min=1, help="with --data: use every k-th scan")] = 1,
    all_returns: Annotated[
        bool, typer.Option(help="with --data: Pole-Images from every return (no segmentation), as before")
    ] = False,
    sensor: Annotated[
        SensorChoice | None,
        typer.Option(help="with --data: read the scans as this sensor's (default: the data set's, or told)"),
    ] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the reports as JSON")] = None,
) -> None:
    """Cross-session identification: Recall@1/5/10 and MRR of IRIS and the encoders, by range."""
    from poleimage.evaluation.retrieval import (
        cross_session_set,
        evaluate_retrieval,
        within_session_set,
    )
    from poleimage.sim import load_dataset

    writable_file(json_path, "--json")
    protocols = protocol or ["scan-pass", "scan", "pass"]
    for p in protocols:
        if p not in ("scan", "scan-pass", "pass"):
            fail(f"--protocol must be scan, scan-pass or pass, not {p!r}")
    reports = []
    with errors():
        methods = _methods(model or ["CL=default"], iris)
        obs = observations_of(data, obs_path, every, all_returns, None if sensor is None else sensor.value)
        sets = []
        if len(obs.sessions) > 1:
            sets = [cross_session_set(obs, p, db_session, per_pole_bin) for p in protocols]  # type: ignore[arg-type]
        else:
            if data is None:
                fail("one session: the within-session protocol needs --data for the poses")
            sets = [within_session_set(obs, load_dataset(data).sessions[0].poses)]
        names = list(methods)
        for rs in sets:
            with progress(f"{rs.protocol}: ranking") as update:

                def step(name: str, update: Callable[[int, int], None] = update) -> None:
                    update(names.index(name), len(names))

                rep = evaluate_retrieval(rs, methods, str(data or obs_path), step)
            reports.append(rep)
            _retrieval_table(rep)
    write_json(json_path, [r.to_json() for r in reports])


def _retrieval_table(rep: object) -> None:
    from poleimage.evaluation.retrieval import RetrievalReport

    assert isinstance(rep, RetrievalReport)
    table = Table(title=f"{rep.protocol}: {rep.queries} queries against {rep.database} poles ({rep.data})")
    for col in ("method", "range", "queries", "R@1", "R@5", "R@10", "MRR"):
        table.add_column(col, justify="left" if col in ("method", "range") else "right")
    for name, ranks in rep.overall.items():
        rows = [("all", ranks), *rep.by_range.get(name, {}).items()]
        for key, r in rows:
            scores = [f"{r.recall(k):.3f}" for k in (1, 5, 10)] + [f"{r.mrr:.3f}"]
            table.add_row(name, key, str(len(r.ranks)), *scores)
    out.print(table)
