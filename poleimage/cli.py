"""The ``poleimage`` command. Each command turns library errors into a message and an exit code."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal, NoReturn, cast

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from poleimage.errors import PoleImageError

if TYPE_CHECKING:
    from poleimage.evaluation.retrieval import Method
    from poleimage.training.change_scorer import ReplayedPass, ScorerMeasure
    from poleimage.training.tracking import Observations

app = typer.Typer(
    help="Pole-Image: pole-anchored LiDAR descriptors for fleet map maintenance.", no_args_is_help=True
)
eval_app = typer.Typer(
    help="Measure: realism, detection, retrieval, the service end to end.", no_args_is_help=True
)
bench_app = typer.Typer(help="Speed benchmarks; the figures go into README.md.", no_args_is_help=True)
app.add_typer(eval_app, name="eval")
app.add_typer(bench_app, name="bench")
console = Console(stderr=True)
out = Console()


@app.callback()
def _main(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="log progress details")] = False,
) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )


class SensorChoice(StrEnum):
    hdl64e = "HDL-64E"
    hdl32e = "HDL-32E"
    vlp16 = "VLP-16"


def _fail(message: str) -> NoReturn:
    console.print(f"[red]error:[/red] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


@contextmanager
def _errors() -> Iterator[None]:
    try:
        yield
    except PoleImageError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"{exc.filename or ''}: {exc.strerror or exc}")


def _writable_file(path: Path | None, what: str) -> None:
    """Fail now, not after a long run, when ``path`` cannot be written."""
    if path is not None and not path.parent.is_dir():
        _fail(f"{what} {path}: folder {path.parent} does not exist")


@contextmanager
def _progress(label: str) -> Iterator[Callable[[int, int], None]]:
    with Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
        auto_refresh=False,  # no render thread: it would take time from what the benchmarks measure
    ) as bar:
        task = bar.add_task(label, total=None)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total, refresh=True)

        yield update


def _write_json(path: Path | None, payload: object) -> None:
    if path is not None:
        path.write_text(json.dumps(payload, indent=2) + "\n")
        console.print(f"wrote {path}")


def _change_kinds(text: str) -> tuple[str, ...]:
    from poleimage.sim.config import ALL_CHANGE_KINDS, CHANGE_KINDS

    if text == "basic":
        return CHANGE_KINDS
    if text == "all":
        return ALL_CHANGE_KINDS
    kinds = tuple(k.strip() for k in text.split(",") if k.strip())
    unknown = [k for k in kinds if k not in ALL_CHANGE_KINDS]
    if unknown or not kinds:
        what = f"no such kind: {', '.join(unknown)}" if unknown else "no kind given"
        _fail(f"--change-kinds: {what}; give 'basic', 'all' or some of " + ", ".join(ALL_CHANGE_KINDS))
    return kinds


@app.command()
def sim(
    out_dir: Annotated[Path, typer.Option("--out", help="folder to write the data set into (empty or new)")],
    seed: Annotated[int, typer.Option(help="random seed: the same seed gives the same bytes")] = 0,
    size: Annotated[
        str, typer.Option(help="preset: default (several km, 3 sessions), small or tiny")
    ] = "default",
    sessions: Annotated[int | None, typer.Option(help="number of sessions (days)")] = None,
    route_length: Annotated[float | None, typer.Option(help="metres driven per session")] = None,
    scan_spacing: Annotated[float | None, typer.Option(help="metres between consecutive scans")] = None,
    changes: Annotated[int | None, typer.Option(help="static changes introduced per later session")] = None,
    change_kinds: Annotated[
        str | None,
        typer.Option(
            help="the kinds of change, drawn in turn: 'basic' (furniture added, removed, moved; poles "
            "removed, added: the default), 'all' (also sign plates removed, poles tilted, trees felled, "
            "bus shelters and fence, wall or hedge segments built), or kind names, comma-separated"
        ),
    ] = None,
    sensor: Annotated[SensorChoice | None, typer.Option(help="the beam pattern")] = None,
    narrow_streets: Annotated[
        float | None, typer.Option(help="share of side streets that are narrow, facades close to the drive")
    ] = None,
    preview: Annotated[Path | None, typer.Option(help="also draw a top view into this PNG")] = None,
    overwrite: Annotated[bool, typer.Option(help="replace a non-empty output folder")] = False,
    json_path: Annotated[Path | None, typer.Option("--json", help="write a summary as JSON")] = None,
) -> None:
    """Simulate a multi-session LiDAR data set of a procedural city, in KITTI layout with ground truth."""
    from pydantic import ValidationError

    from poleimage.sim import SimConfig, simulate

    if size not in ("default", "small", "tiny"):
        _fail(f"--size must be default, small or tiny, not {size!r}")
    _writable_file(preview, "--preview")
    _writable_file(json_path, "--json")
    preset: Literal["default", "small", "tiny"] = size  # type: ignore[assignment]
    cfg = SimConfig.preset(preset, seed=seed)
    try:
        data = cfg.model_dump()
        if sessions is not None:
            data["sessions"]["count"] = sessions
        if route_length is not None:
            data["sessions"]["route_length_m"] = route_length
        if scan_spacing is not None:
            data["sessions"]["scan_spacing_m"] = scan_spacing
        if changes is not None:
            data["changes"]["per_session"] = changes
        if change_kinds is not None:
            data["changes"]["kinds"] = _change_kinds(change_kinds)
        if sensor is not None:
            data["sensor"]["model"] = sensor.value
        if narrow_streets is not None:
            data["city"]["narrow_street_p"] = narrow_streets
        cfg = SimConfig.model_validate(data)
    except ValidationError as exc:
        _fail(f"invalid simulator settings:\n{exc}")
    t0 = time.perf_counter()
    with _errors(), _progress("simulating scans") as update:
        ds = simulate(cfg, out_dir, progress=update, overwrite=overwrite)
    elapsed = time.perf_counter() - t0
    n_scans = sum(len(s) for s in ds.sessions)
    poles = {p.id for s in ds.sessions for p in s.poles}
    summary = {
        "out": str(out_dir),
        "seed": seed,
        "sessions": len(ds.sessions),
        "scans": n_scans,
        "poles": len(poles),
        "changes": len(ds.changes),
        "road_length_km": float(ds.meta["city"]["road_length_m"]) / 1000,  # type: ignore[index]
        "seconds": round(elapsed, 1),
    }
    out.print(
        f"wrote {n_scans} scans in {len(ds.sessions)} sessions, {len(poles)} poles, "
        f"{len(ds.changes)} changes, "
        f"{summary['road_length_km']:.1f} km of road to {out_dir} in {elapsed:.0f} s"
    )
    with _errors():
        if preview is not None:
            from poleimage.sim.preview import draw_preview

            draw_preview(ds, preview)
            out.print(f"preview: {preview}")
        _write_json(json_path, summary)


@app.command("preview")
def preview_cmd(
    data: Annotated[Path, typer.Argument(help="a simulated data-set folder")],
    png: Annotated[Path, typer.Argument(help="the PNG to write")],
) -> None:
    """Draw the top view of a simulated data set: poles by kind, drives, changes."""
    from poleimage.sim import load_dataset
    from poleimage.sim.preview import draw_preview

    with _errors():
        ds = load_dataset(data)
        draw_preview(ds, png)
    out.print(f"preview: {png}")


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
    _writable_file(json_path, "--json")
    from poleimage.evaluation.realism import dataset_realism, relative_gaps, summarise
    from poleimage.sim import load_dataset

    with _errors():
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
    _write_json(json_path, {"simulated": simulated.to_json(), "real": real.to_json(), "relative_gap": gaps})


@app.command()
def detect(
    scans: Annotated[list[Path], typer.Argument(help="scan files (any format the service reads)")],
    sensor: Annotated[SensorChoice | None, typer.Option(help="the beam pattern; default: told")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the poles as JSON")] = None,
) -> None:
    """Detect the poles in scans as the service does (its reader, its pipeline and settings, its names);
    print them (sensor frame, metres) or write them as JSON: {file: [detection, ...]}."""
    from poleimage.descriptor.encoder import Encoder
    from poleimage.io.formats import read_scan_bytes
    from poleimage.pipeline import ScanPipeline

    _writable_file(json_path, "--json")
    result = {}
    with _errors():
        pipeline = ScanPipeline(Encoder.load())
        for path in scans:
            found = pipeline.process(read_scan_bytes(path.read_bytes(), path.name), sensor and sensor.value)
            dets = [found.describe(i) for i in range(len(found.poles))]
            result[str(path)] = dets
            if json_path is None:
                table = Table(title=f"{path}: {len(dets)} poles within {pipeline.config.max_range_m:.0f} m")
                for col in ("x", "y", "z", "range_m", "radius_m", "height_m", "score", "movable"):
                    table.add_column(col, justify="right")
                for d in dets:
                    numbers = (
                        f"{d[c]:.2f}" for c in ("x", "y", "z", "range_m", "radius_m", "height_m", "score")
                    )
                    table.add_row(*numbers, "yes" if d["movable"] else "")
                out.print(table)
    if json_path is not None:
        _write_json(json_path, result)


@eval_app.command("detection")
def eval_detection(
    data: Annotated[Path, typer.Option("--data", help="a simulated data set or a KITTI-layout folder")],
    every: Annotated[int, typer.Option(min=1, help="use every k-th scan")] = 1,
    max_range: Annotated[float, typer.Option(min=1.0, help="score poles within this range, m")] = 20.0,
    match: Annotated[
        float | None, typer.Option(help="match radius, m (default 0.5 simulated, 0.7 real)")
    ] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the report as JSON")] = None,
) -> None:
    """Score pole detection: precision, recall and axis error, overall, by range and by kind."""
    from poleimage.evaluation.detection import RANGE_KEYS, evaluate_detection
    from poleimage.sim import load_dataset

    _writable_file(json_path, "--json")
    with _errors(), _progress("detecting") as update:
        report = evaluate_detection(
            load_dataset(data), every=every, max_range_m=max_range, match_m=match, progress=update
        )
    table = Table(
        title=f"pole detection on {data} ({report.scans} scans, match {report.match_m} m, "
        f"within {report.max_range_m:.0f} m)"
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
    _write_json(json_path, report.to_json())


@bench_app.command("sim")
def bench_sim(
    scans: Annotated[int, typer.Option(min=1, help="scans to time")] = 50,
    sensor: Annotated[SensorChoice, typer.Option(help="the beam pattern")] = SensorChoice.hdl64e,
    threads: Annotated[int, typer.Option(min=0, help="ray-casting threads (1 = one core, 0 = all)")] = 1,
    seed: Annotated[int, typer.Option()] = 0,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the timings as JSON")] = None,
) -> None:
    """Time the simulation of single scans (ray casting, noise, labels) in the default city."""
    _writable_file(json_path, "--json")
    from poleimage.evaluation.speed import bench_sim_scans

    with _errors(), _progress("timing scans") as update:
        res = bench_sim_scans(
            n_scans=scans, sensor=sensor.value, nthreads=threads, seed=seed, progress=update
        )
    out.print(
        f"{res['sensor']}: median {res['median_ms']:.1f} ms, p90 {res['p90_ms']:.1f} ms per scan "
        f"({res['median_points']:.0f} points, {res['triangles']} triangles, {threads} thread(s)); "
        f"scene built in {res['scene_build_s']:.1f} s"
    )
    _write_json(json_path, res)


@bench_app.command("detect")
def bench_detect(
    data: Annotated[Path, typer.Option("--data", help="a KITTI-layout folder or simulated data set")],
    scans: Annotated[int, typer.Option(min=1, help="scans to time (cycled if the data has fewer)")] = 50,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the timings as JSON")] = None,
) -> None:
    """Time pole detection per scan (ground, grid, refinement), single-threaded."""
    from poleimage.evaluation.speed import bench_detect_scans
    from poleimage.sim import load_dataset

    _writable_file(json_path, "--json")
    with _errors(), _progress("timing scans") as update:
        res = bench_detect_scans(load_dataset(data), n_scans=scans, progress=update)
    out.print(
        f"detect_poles: median {res['median_ms']:.1f} ms, p90 {res['p90_ms']:.1f} ms per scan "
        f"({res['median_points']:.0f} points, {res['scans']} scans of {data})"
    )
    _write_json(json_path, res)


@bench_app.command("evidence")
def bench_evidence(
    data: Annotated[
        Path, typer.Option("--data", help="a KITTI-layout folder or simulated data set, with poses")
    ],
    scans: Annotated[int, typer.Option(min=1, help="scans to time (cycled if the data has fewer)")] = 50,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the timings as JSON")] = None,
) -> None:
    """Time the change evidence of a scan (its range-image view, each detected pole's votes), one thread."""
    from poleimage.evaluation.speed import bench_evidence_scans
    from poleimage.sim import load_dataset

    _writable_file(json_path, "--json")
    with _errors(), _progress("timing scans") as update:
        res = bench_evidence_scans(load_dataset(data), n_scans=scans, progress=update)
    out.print(
        f"evidence: median {res['median_ms']:.1f} ms per scan (view {res['view_median_ms']:.1f} ms, "
        f"{res['per_pole_median_ms']:.1f} ms per pole, {res['median_poles']:.0f} poles), {res['scans']} scans"
    )
    _write_json(json_path, res)


def _observations(
    data: Path | None, obs_path: Path | None, every: int, all_returns: bool = False
) -> Observations:
    """Observations from a file (``--obs``), or tracked now in the data set (``--data``); their Pole-Images
    from the static returns, or from every return with ``all_returns``."""
    from poleimage.sim import load_dataset
    from poleimage.training.tracking import Observations, TrackingConfig, collect

    if obs_path is not None and obs_path.exists():
        return Observations.load(obs_path)
    if data is None:
        _fail("give --data (a data set folder) or --obs (an observations file that exists)")
    with _progress("tracking poles") as update:
        cfg = TrackingConfig(segmented=not all_returns)
        obs = collect(load_dataset(data), cfg, every=every, progress=update)
    if obs_path is not None:
        obs.save(obs_path)
        console.print(f"wrote {obs_path}")
    return obs


@app.command("collect")
def collect_cmd(
    data: Annotated[
        Path, typer.Option("--data", help="a simulated data set or KITTI-layout folder with poses")
    ],
    obs_path: Annotated[Path, typer.Option("--out", help="observations file to write (.npz)")],
    every: Annotated[int, typer.Option(min=1, help="use every k-th scan")] = 1,
    all_returns: Annotated[
        bool, typer.Option(help="draw the Pole-Images from every return (no segmentation), as before")
    ] = False,
) -> None:
    """Track poles across the scans of each session and save their Pole-Images (training and evaluation),
    drawn from the returns the segmenter calls static."""
    _writable_file(obs_path, "--out")
    with _errors():
        if obs_path.exists():
            obs_path.unlink()
        obs = _observations(data, obs_path, every, all_returns)
    out.print(f"{len(obs)} observations of {obs.n_tracks} tracks in {len(obs.sessions)} session(s)")


class LossChoice(StrEnum):
    contrastive = "contrastive"
    supervised = "supervised"


train_app = typer.Typer(
    help="Train the encoder (options below, no sub-command) or the segmenter (`train segmenter`).",
    invoke_without_command=True,
)
app.add_typer(train_app, name="train")


@train_app.callback()
def train(
    ctx: typer.Context,
    out_dir: Annotated[
        Path | None, typer.Option("--out", help="run folder: last.pt, best.pt, observations")
    ] = None,
    data: Annotated[Path | None, typer.Option("--data", help="data set to track poles in")] = None,
    obs_path: Annotated[
        list[Path] | None, typer.Option("--obs", help="observations file(s) (from collect), repeatable")
    ] = None,
    loss: Annotated[LossChoice, typer.Option(help="contrastive (NT-Xent) or supervised (siamese)")] = (
        LossChoice.contrastive
    ),
    epochs: Annotated[int, typer.Option(min=1)] = 30,
    views: Annotated[int, typer.Option(min=2, help="observations per track in a batch")] = 2,
    batch_tracks: Annotated[int, typer.Option(min=2, help="tracks per batch")] = 64,
    hard_negatives: Annotated[bool, typer.Option(help="batches of look-alike tracks")] = False,
    link_sessions: Annotated[bool, typer.Option(help="one label for tracks at one place")] = False,
    seed: Annotated[int, typer.Option()] = 0,
    channels: Annotated[str | None, typer.Option(help="encoder channels per stage, e.g. 12,24,48")] = None,
    every: Annotated[int, typer.Option(min=1, help="with --data: use every k-th scan")] = 1,
    resume: Annotated[bool, typer.Option(help="continue from OUT/last.pt")] = False,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="write the best checkpoint's metrics")
    ] = None,
) -> None:
    """Train the IrisEncoder on poles tracked without labels; checkpoints each epoch, resumable."""
    if ctx.invoked_subcommand is not None:
        return
    if out_dir is None:
        _fail("--out is required: the run folder of the encoder's training (or: poleimage train segmenter)")
    from poleimage.descriptor.model import EncoderConfig, IrisEncoder
    from poleimage.training.trainer import TrainConfig
    from poleimage.training.trainer import train as run_training

    _writable_file(json_path, "--json")
    cfg = TrainConfig(
        loss=loss.value,
        epochs=epochs,
        views=views,
        batch_tracks=batch_tracks,
        hard_negatives=hard_negatives,
        link_sessions=link_sessions,
        seed=seed,
    )
    model_config = EncoderConfig()
    if channels is not None:
        try:
            model_config = EncoderConfig(channels=tuple(int(c) for c in channels.split(",")))
            IrisEncoder(model_config)
        except (ValueError, AssertionError):
            _fail(f"--channels must be {len(model_config.pools)} positive integers, not {channels!r}")
    with _errors():
        out_dir.mkdir(parents=True, exist_ok=True)
        if obs_path and len(obs_path) > 1:
            from poleimage.training.tracking import Observations

            obs = Observations.concat([Observations.load(p) for p in obs_path])
        else:
            obs = _observations(data, obs_path[0] if obs_path else out_dir / "observations.npz", every)
        with _progress("training") as update:
            best = run_training(
                obs, out_dir, cfg, model_config, resume=resume, progress=lambda d, t, _m: update(d, t)
            )
    h = best["history"]
    out.print(
        f"best epoch {best['epoch']} of {len(h)}: validation Recall@1 {best['metrics']['val_recall1']:.3f}, "
        f"{sum(e['seconds'] for e in h):.0f} s in all; wrote {out_dir / 'best.pt'}"
    )
    _write_json(json_path, {k: best[k] for k in ("training", "data", "history", "epoch", "metrics")})


_SEGMENTER_CHANNELS = (16, 32, 64, 128)  # SegmenterConfig's default, without importing torch at start-up


def _channel_list(text: str) -> tuple[int, ...]:
    """``--channels``: positive whole numbers, comma-separated, at least two levels."""
    try:
        levels = tuple(int(c) for c in text.split(","))
    except ValueError:
        levels = ()
    if len(levels) < 2 or min(levels) < 1:
        raise typer.BadParameter(
            f"{text!r}: give two or more positive whole numbers, comma-separated", param_hint="--channels"
        )
    return levels


@train_app.command("segmenter")
def train_segmenter_cmd(
    data: Annotated[list[Path], typer.Option("--data", help="labelled data set(s) to train on, repeatable")],
    out_dir: Annotated[Path, typer.Option("--out", help="run folder: last.pt, best.pt")],
    val: Annotated[
        list[Path] | None, typer.Option("--val", help="labelled data set(s) that choose the best epoch")
    ] = None,
    every: Annotated[int, typer.Option(min=1, help="use every k-th scan of --data")] = 3,
    val_every: Annotated[int, typer.Option(min=1, help="use every k-th scan of --val")] = 8,
    epochs: Annotated[int, typer.Option(min=1)] = 12,
    batch: Annotated[int, typer.Option(min=1, help="scans per step")] = 4,
    seed: Annotated[int, typer.Option()] = 0,
    weight_power: Annotated[
        float, typer.Option(min=0.0, max=1.0, help="class weights: each class's share to the minus this")
    ] = 0.25,
    lovasz: Annotated[
        float, typer.Option(min=0.0, help="weight of the Lovasz-softmax loss beside the cross-entropy")
    ] = 0.0,
    paste_people: Annotated[
        int, typer.Option(min=0, help="people of the training scans pasted into each scan as it is drawn")
    ] = 8,
    paste_two_wheelers: Annotated[
        int, typer.Option(min=0, help="parked bicycles and motorcycles pasted into each scan as it is drawn")
    ] = 0,
    paste_furniture: Annotated[
        int, typer.Option(min=0, help="pieces of street furniture pasted into each scan as it is drawn")
    ] = 0,
    thin_weight: Annotated[
        float,
        typer.Option(
            min=0.01,
            help="returns of trunks, poles, signs, furniture and parked two-wheelers weigh this many times "
            "their class",
        ),
    ] = 1.0,
    roughness: Annotated[
        bool, typer.Option(help="feed the network the range's roughness along the azimuth as a channel")
    ] = True,
    channels: Annotated[
        str,
        typer.Option(
            help="channels per U-Net level, comma-separated (each level halves the cell grid; the range "
            "image gets empty rows below where its lasers do not divide evenly)"
        ),
    ] = ",".join(str(c) for c in _SEGMENTER_CHANNELS),
    threads: Annotated[int, typer.Option(min=1, help="PyTorch threads")] = 2,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="write the best checkpoint's metrics")
    ] = None,
) -> None:
    """Train the range-image segmenter (static, vehicle, person, foliage) on labelled scans."""
    from poleimage.segmentation.classes import CLASS_NAMES
    from poleimage.segmentation.model import SegmenterConfig
    from poleimage.training.segmenter import SegmenterTrainConfig, labelled_scans, train_segmenter

    _writable_file(json_path, "--json")
    levels = _channel_list(channels)
    cfg = SegmenterTrainConfig(
        epochs=epochs,
        batch=batch,
        seed=seed,
        weight_power=weight_power,
        lovasz=lovasz,
        paste_people=paste_people,
        paste_two_wheelers=paste_two_wheelers,
        paste_furniture=paste_furniture,
        thin_weight=thin_weight,
        threads=threads,
    )
    with _errors():
        train_scans = labelled_scans(data, every)
        val_scans = labelled_scans(val or [], val_every)
        with _progress("training the segmenter") as update:
            best = train_segmenter(
                train_scans,
                val_scans,
                out_dir,
                cfg,
                SegmenterConfig(roughness=roughness, channels=levels),
                progress=update,
                data={"train": [str(p) for p in data], "val": [str(p) for p in val or []], "every": every},
            )
    h = best["history"]
    ious = ", ".join(f"{n} {v:.3f}" for n, v in zip(CLASS_NAMES, best["metrics"]["val_iou"], strict=True))
    out.print(
        f"best epoch {best['epoch']} of {len(h)}: validation IoU {ious}; "
        f"{sum(e['seconds'] for e in h):.0f} s in all; wrote {out_dir / 'best.pt'}"
    )
    _write_json(json_path, {k: best[k] for k in ("training", "data", "history", "epoch", "metrics")})


def _scorer_table(title: str, measures: Mapping[str, ScorerMeasure]) -> Table:
    table = Table(title=title)
    for col in (
        "scorer",
        "changed",
        "unchanged",
        "ROC AUC",
        "recall @1 % (thr.)",
        "recall @5 % (thr.)",
        "recall @10 % (thr.)",
        "default thr.",
        "recall / false alarms at it",
        "precision @ recall 0.9",
        "recall @ precision 0.8",
    ):
        table.add_column(col, justify="left" if col == "scorer" else "right")
    for name, m in measures.items():
        table.add_row(
            name,
            str(m.changed),
            str(m.unchanged),
            f"{m.auc:.3f}",
            *(f"{m.recall_at[r]:.2f} ({m.threshold_at[r]:.3f})" for r in (0.01, 0.05, 0.1)),
            f"{m.default_threshold:.3f}",
            f"{m.recall_at_default:.2f} / {m.false_alarms_at_default:.3f}",
            f"{m.precision_at_recall_90:.3f}",
            f"{m.recall_at_precision_80:.2f}",
        )
    return table


def _replayed(data: Path, label: str) -> list[ReplayedPass]:
    from poleimage.descriptor.encoder import Encoder
    from poleimage.pipeline import ScanPipeline
    from poleimage.sim import load_dataset
    from poleimage.training.change_scorer import replay

    ds = load_dataset(data)
    if not ds.simulated:
        _fail(f"{data}: the change scorer needs the simulator's changes; this is not a simulated data set")
    pipeline = ScanPipeline(Encoder.load(None))
    with _progress(label) as update:
        return replay(ds, pipeline, progress=lambda stage, done, total: update(done, total))


@train_app.command("change-scorer")
def train_change_scorer_cmd(
    data: Annotated[Path, typer.Option("--data", help="a simulated city of 2 or more sessions")],
    out_path: Annotated[
        Path, typer.Option("--out", help="the scorer, JSON (poleimage/models/change_scorer.json)")
    ],
    l2: Annotated[float, typer.Option(min=0.0, help="L2 penalty on the standardised weights")] = 1e-3,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the training figures")] = None,
    all_features: Annotated[
        bool, typer.Option(help="fit every feature, the doubted share too (default: all but it)")
    ] = False,
) -> None:
    """Fit the change scorer (a logistic regression over each region of change evidence) on a simulated
    city's passes, replayed as the service makes them; its default threshold: the score 1 % of the city's
    unchanged passes exceed."""
    from poleimage.change.scorer import FEATURES, TRAINED_FEATURES, VolumeScorer
    from poleimage.training.change_scorer import fit_scorer, measure, region_table

    _writable_file(out_path, "--out")
    _writable_file(json_path, "--json")
    with _errors():
        passes = _replayed(data, "replaying the city")
        x, y = region_table(passes)
        label = f"{data.name}: {len(x)} regions, {int(y.sum())} real"
        features = FEATURES if all_features else TRAINED_FEATURES
        scorer = fit_scorer(passes, l2, trained_on=label, features=features)
        scorer.save(out_path)
        res = measure(passes, {"learned": scorer, "volume": VolumeScorer()})
    out.print(
        f"{len(passes)} passes, {len(x)} regions ({int(y.sum())} real changes); wrote {out_path} "
        f"({scorer.version})",
        soft_wrap=True,
    )
    out.print(_scorer_table("on the training city", res))
    out.print("weights (per SD): " + ", ".join(f"{n} {w:+.2f}" for n, w in scorer.explain()[:6]))
    _write_json(json_path, {"scorer": scorer.to_json(), "measures": {k: v.to_json() for k, v in res.items()}})


@eval_app.command("change-scorer")
def eval_change_scorer(
    data: Annotated[Path, typer.Option("--data", help="a simulated city the scorer was not trained on")],
    scorer_path: Annotated[
        Path | None, typer.Option("--scorer", help="a scorer JSON (default: the shipped one)")
    ] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the figures")] = None,
    roc: Annotated[Path | None, typer.Option(help="draw the ROC curves into this PNG")] = None,
) -> None:
    """The change scorer against the volume of the largest region: changed and unchanged passes of a
    simulated city, replayed as the service makes them, each pass judged after each of its scans (ROC AUC,
    recall at 1, 5 and 10 % false alarms with the threshold of each, and at the scorer's default
    threshold)."""
    from poleimage.change.scorer import RegionScorer, VolumeScorer
    from poleimage.evaluation.evidence import roc_png
    from poleimage.training.change_scorer import measure

    _writable_file(json_path, "--json")
    _writable_file(roc, "--roc")
    with _errors():
        scorer = RegionScorer.load(scorer_path) if scorer_path else RegionScorer.default()
        passes = _replayed(data, "replaying the city")
        res = measure(passes, {scorer.version: scorer, "volume": VolumeScorer()})
        if roc is not None:
            m = next(iter(res.values()))
            title = f"{data.name}: {m.changed} changed, {m.unchanged} unchanged passes"
            roc_png({name: v.scores for name, v in res.items()}, roc, title)
            console.print(f"wrote {roc}")
    out.print(f"{scorer.version} against the largest region's volume, {len(passes)} passes", soft_wrap=True)
    out.print(_scorer_table(data.name, res))
    _write_json(json_path, {k: v.to_json() for k, v in res.items()})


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

    _writable_file(json_path, "--json")
    with _errors():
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
    _write_json(json_path, {"model": seg.version, **rep.to_json()})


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
    json_path: Annotated[Path | None, typer.Option("--json", help="write the reports as JSON")] = None,
) -> None:
    """Cross-session identification: Recall@1/5/10 and MRR of IRIS and the encoders, by range."""
    from poleimage.evaluation.retrieval import (
        cross_session_set,
        evaluate_retrieval,
        within_session_set,
    )
    from poleimage.sim import load_dataset

    _writable_file(json_path, "--json")
    protocols = protocol or ["scan-pass", "scan", "pass"]
    for p in protocols:
        if p not in ("scan", "scan-pass", "pass"):
            _fail(f"--protocol must be scan, scan-pass or pass, not {p!r}")
    reports = []
    with _errors():
        methods = _methods(model or ["CL=default"], iris)
        obs = _observations(data, obs_path, every, all_returns)
        sets = []
        if len(obs.sessions) > 1:
            sets = [cross_session_set(obs, p, db_session, per_pole_bin) for p in protocols]  # type: ignore[arg-type]
        else:
            if data is None:
                _fail("one session: the within-session protocol needs --data for the poses")
            sets = [within_session_set(obs, load_dataset(data).sessions[0].poses)]
        names = list(methods)
        for rs in sets:
            with _progress(f"{rs.protocol}: ranking") as update:

                def step(name: str, update: Callable[[int, int], None] = update) -> None:
                    update(names.index(name), len(names))

                rep = evaluate_retrieval(rs, methods, str(data or obs_path), step)
            reports.append(rep)
            _retrieval_table(rep)
    _write_json(json_path, [r.to_json() for r in reports])


@eval_app.command("drift")
def eval_drift(
    obs_path: Annotated[Path, typer.Option("--obs", help="observations of a simulated data set (collect)")],
    data: Annotated[Path, typer.Option("--data", help="the simulated data set they come from (its changes)")],
    model: Annotated[Path | None, typer.Option(help="encoder checkpoint (default: the bundled one)")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the figures as JSON")] = None,
) -> None:
    """ROC AUC of descriptor drift between a pole's pass images in session 0 and a later session: poles a
    real change touched against the rest."""
    from poleimage.descriptor.encoder import Encoder
    from poleimage.evaluation.drift import drift_separation
    from poleimage.sim import load_dataset
    from poleimage.training.tracking import Observations

    _writable_file(json_path, "--json")
    with _errors():
        ds = load_dataset(data)
        if not ds.simulated:
            _fail(f"{data}: drift needs the simulator's changes; this is not a simulated data set")
        enc = Encoder.load(model)
        res = drift_separation(Observations.load(obs_path), ds.changes, enc)
    out.print(
        f"{res.pairs} pole-session pairs, {res.changed} changed: ROC AUC {res.auc:.3f}; recall "
        + ", ".join(f"{v:.2f} at {r:.0%} false alarms" for r, v in res.recall_at.items())
    )
    _write_json(
        json_path,
        {
            "model": enc.version,
            "pairs": res.pairs,
            "changed": res.changed,
            "auc": res.auc,
            "recall_at": {str(r): v for r, v in res.recall_at.items()},
        },
    )


@eval_app.command("evidence")
def eval_evidence(
    data: Annotated[Path, typer.Option("--data", help="a simulated data set (its poles, poses and changes)")],
    labels: Annotated[
        str, typer.Option(help="'segmenter' (the bundled one, as the service runs) or 'true' (the bound)")
    ] = "segmenter",
    pass_range: Annotated[float, typer.Option(help="scans within this of a pole vote, metres")] = 15.0,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the figures as JSON")] = None,
    roc: Annotated[Path | None, typer.Option(help="draw the ROC curves into this PNG")] = None,
) -> None:
    """ROC AUC of visibility-aware change evidence: each surveyed pole's pass in a later session against
    session 0, where both saw; poles a real change touched against the rest."""
    from poleimage.evaluation.evidence import LabelSource, evidence_scores, roc_png, separation
    from poleimage.sim import load_dataset

    if labels not in ("segmenter", "true"):
        _fail(f"--labels must be 'segmenter' or 'true', not {labels!r}")
    source = cast(LabelSource, labels)
    _writable_file(json_path, "--json")
    _writable_file(roc, "--roc")
    with _errors():
        ds = load_dataset(data)
        if not ds.simulated:
            _fail(f"{data}: evidence needs the simulator's changes; this is not a simulated data set")
        with _progress("voting") as update:
            scores = evidence_scores(ds, source, pass_range_m=pass_range, progress=update)
        res = separation(scores, source)
        if roc is not None:
            roc_png(res.curves, roc, f"change evidence, {labels} labels: {res.pairs} pole-session pairs")
            console.print(f"wrote {roc}")
    out.print(
        f"one pass: {res.pairs} pole-session pairs, {res.changed} changed ({labels} labels): ROC AUC "
        f"{res.auc:.3f}; "
        + ", ".join(f"recall {v:.2f} at {r:.0%} false alarms" for r, v in res.recall_at.items())
    )
    out.print(
        f"two passes confirmed: {res.confirmed_pairs} pairs, {res.confirmed_changed} changed: ROC AUC "
        f"{res.confirmed_auc:.3f}; "
        + ", ".join(f"recall {v:.2f} at {r:.0%} false alarms" for r, v in res.confirmed_recall_at.items())
    )
    table = Table(title="by kind of change (recall at the first rate)")
    for col in ("kind", "pairs", "recall"):
        table.add_column(col, justify="left" if col == "kind" else "right")
    for kind, (n, rec) in res.by_kind.items():
        table.add_row(kind, str(n), f"{rec:.2f}")
    out.print(table)
    _write_json(
        json_path,
        {
            "labels": labels,
            "pairs": res.pairs,
            "changed": res.changed,
            "auc": res.auc,
            "recall_at": {str(r): v for r, v in res.recall_at.items()},
            "by_kind": {k: {"pairs": n, "recall": v} for k, (n, v) in res.by_kind.items()},
            "confirmed": {
                "pairs": res.confirmed_pairs,
                "changed": res.confirmed_changed,
                "auc": res.confirmed_auc,
                "recall_at": {str(r): v for r, v in res.confirmed_recall_at.items()},
            },
            "scores": [
                {
                    "pole": p.pole_id,
                    "session": p.session,
                    "score": p.score,
                    "compared": p.compared,
                    "changes": list(p.changes),
                }
                for p in scores
            ],
        },
    )


@app.command("changes")
def changes_cmd(
    reference: Annotated[Path, typer.Argument(help="the reference drive: KITTI layout with poses.txt")],
    observed: Annotated[Path, typer.Argument(help="the later drive of the same streets, same world frame")],
    calibration: Annotated[
        Path | None,
        typer.Option(
            help="change-evidence thresholds as JSON: the service's calibration (GET "
            "/v1/calibrations/latest) whose 'thresholds.evidence' it takes, or a Thresholds object with "
            "'scorer' naming the shipped scorer's version; default: the shipped "
            "scorer's default threshold"
        ),
    ] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the changes as JSON")] = None,
) -> None:
    """The changes of a later drive against a reference drive, without a service: the service's map
    building from a map drive and its change policy (visibility-aware evidence per pass) on arrays."""
    from poleimage.change.drift import Thresholds
    from poleimage.change.drives import compare_drives
    from poleimage.change.scorer import RegionScorer
    from poleimage.descriptor.encoder import Encoder
    from poleimage.pipeline import ScanPipeline
    from poleimage.sim import load_dataset

    _writable_file(json_path, "--json")
    with _errors():
        thresholds = None
        if calibration is not None:
            try:
                doc = json.loads(calibration.read_text())
                doc = doc.get("thresholds", {}).get("evidence", doc) if "thresholds" in doc else doc
                thresholds = Thresholds.from_json(doc)
            except (ValueError, KeyError, TypeError, AttributeError) as e:
                _fail(f"--calibration {calibration}: not a calibration with evidence thresholds ({e})")
            scorer = RegionScorer.default().version
            if doc.get("scorer", "volume") != scorer:
                _fail(
                    f"--calibration {calibration}: thresholds set on {doc.get('scorer', 'volume')} scores; "
                    f"this version scores with {scorer}: calibrate again"
                )
        ref, obs = (load_dataset(p) for p in (reference, observed))
        if len(ref.sessions) != 1 or len(obs.sessions) != 1:
            _fail("REF_DIR and OBS_DIR must each be one drive (velodyne/ and poses.txt)")
        pipeline = ScanPipeline(Encoder.load(None))
        with _progress("comparing drives") as update:
            res = compare_drives(
                ref.sessions[0],
                obs.sessions[0],
                pipeline,
                thresholds,
                progress=lambda stage, done, total: update(done, total),
            )
    out.print(f"{res.poles_mapped} poles mapped, {res.poles_compared} seen again, {len(res.changes)} changes")
    table = Table()
    for col in ("kind", "pole x", "pole y", "m^3", "score / threshold", "where"):
        table.add_column(col)
    for c in res.changes:
        j = c.to_json()
        table.add_row(
            j["kind"],
            f"{j['pole']['x']:.2f}",
            f"{j['pole']['y']:.2f}",
            "–" if j["region"] is None else f"{j['region']['volume_m3']:.3f}",
            f"{j['score']:.3f}/{j['threshold']:.3f}",
            j["description"],
        )
    out.print(table)
    _write_json(json_path, res.to_json())


@eval_app.command("semireal")
def eval_semireal(
    data: Annotated[
        Path, typer.Option("--data", help="real scans in KITTI layout with poses and poles_gt.csv")
    ],
    reference: Annotated[str, typer.Option(help="frames of the reference pass, comma-separated")] = "0,1,2",
    observed: Annotated[str, typer.Option(help="frames of the later pass of the same place")] = "3,4,5",
    json_path: Annotated[Path | None, typer.Option("--json", help="write the figures as JSON")] = None,
) -> None:
    """Semi-real changes: boxes of furniture size ray-cast into real scans beside real poles; how many the
    change policy finds, and how many proposals the same passes raise without them."""
    import numpy as np

    from poleimage.descriptor.encoder import Encoder
    from poleimage.evaluation.semireal import semireal_cases
    from poleimage.pipeline import ScanPipeline
    from poleimage.sim import load_dataset

    _writable_file(json_path, "--json")
    with _errors():
        ds = load_dataset(data)
        if len(ds.sessions) != 1 or not ds.sessions[0].poles:
            _fail(f"{data}: one sequence with its poles_gt.csv is needed")
        s = ds.sessions[0]
        at = {f: i for i, f in enumerate(s.frames)}
        try:
            frames = [[int(v) for v in arg.split(",")] for arg in (reference, observed)]
        except ValueError:
            _fail("--reference and --observed take frame numbers, comma-separated")
        missing = [f for part in frames for f in part if f not in at]
        if missing:
            _fail(f"{data}: no frames {missing} (it has {s.frames})")
        ref, obs = ([(s.scan(at[f]).points, s.poses[at[f]]) for f in part] for part in frames)
        poles = np.array([(p.x, p.y) for p in s.poles], np.float64)
        with _progress("cases") as update:
            rep = semireal_cases(ref, obs, ScanPipeline(Encoder.load(None)), poles, progress=update)
    out.print(
        f"{rep.found} of {rep.cases} boxes found; the same passes without a box raised "
        f"{rep.unchanged_proposals} proposals ({rep.poles_compared} poles compared); "
        f"{rep.false_with_box} other proposals beside the boxes"
    )
    for name, (n, f) in rep.by_box.items():
        out.print(f"  {name}: {f} of {n}")
    _write_json(json_path, {**rep.__dict__, "by_box": {k: list(v) for k, v in rep.by_box.items()}})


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


@bench_app.command("encode")
def bench_encode(
    data: Annotated[Path, typer.Option("--data", help="a KITTI-layout folder or simulated data set")],
    model: Annotated[Path | None, typer.Option(help="checkpoint (default: the bundled model)")] = None,
    scans: Annotated[int, typer.Option(min=1, help="scans to time, spread over the data")] = 50,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the timings as JSON")] = None,
) -> None:
    """Time the Pole-Images and descriptors of the poles of one scan, on one thread."""
    from poleimage.evaluation.speed import bench_encode_scans
    from poleimage.sim import load_dataset

    _writable_file(json_path, "--json")
    with _errors(), _progress("timing scans") as update:
        res = bench_encode_scans(load_dataset(data), None if model is None else str(model), scans, update)
    out.print(
        f"encode: median {res['encode_median_ms']:.1f} ms, p90 {res['encode_p90_ms']:.1f} ms per scan "
        f"({res['median_poles']:.0f} poles, at most {res['max_poles']}); "
        f"images {res['image_median_ms']:.1f} ms; {res['parameters']} parameters"
    )
    _write_json(json_path, res)


@bench_app.command("pipeline")
def bench_pipeline(
    data: Annotated[Path, typer.Option("--data", help="a KITTI-layout folder or simulated data set")],
    model: Annotated[Path | None, typer.Option(help="checkpoint (default: the bundled model)")] = None,
    scans: Annotated[int, typer.Option(min=1, help="scans to time, spread over the data")] = 50,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the timings as JSON")] = None,
) -> None:
    """Time one scan stage by stage on one thread: read, segment, ground, detect, image, encode, identify
    (with a pose prior, against the data set's surveyed poles)."""
    from poleimage.evaluation.speed import bench_pipeline as run
    from poleimage.pipeline import PIPELINE_STAGES

    _writable_file(json_path, "--json")
    with _errors(), _progress("timing scans") as update:
        from poleimage.sim import load_dataset

        res = run(load_dataset(data), None if model is None else str(model), scans, progress=update)
    table = Table("stage", "median ms", "p90 ms")
    for stage in ("read", *PIPELINE_STAGES, "identify", "total"):
        table.add_row(stage, f"{res[f'{stage}_median_ms']:.1f}", f"{res[f'{stage}_p90_ms']:.1f}")
    out.print(table)
    out.print(
        f"{res['scans']} scans, median {res['median_points']:.0f} points, {res['median_poles']:.0f} poles; "
        f"{res['identified_share']:.2f} of detections identified among {res['map_poles']} map poles"
    )
    _write_json(json_path, res)


@bench_app.command("map")
def bench_map(
    data: Annotated[Path, typer.Option("--data", help="a simulated data set with three sessions")],
    poles: Annotated[
        int, typer.Option(min=1000, help="poles in the map (the city and distractors)")
    ] = 1_000_000,
    queries: Annotated[int, typer.Option(min=1, help="scans of session 1 to identify")] = 200,
    every: Annotated[
        int, typer.Option(min=1, help="every k-th scan of sessions 0 and 2 for descriptors")
    ] = 2,
    hnsw_m: Annotated[int, typer.Option(min=4, help="HNSW graph degree")] = 48,
    ef_search: Annotated[int, typer.Option(min=8, help="HNSW search effort")] = 512,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the figures as JSON")] = None,
) -> None:
    """Identification in a map of a million poles: with a pose prior (k-d tree region) and without (HNSW
    descriptor search); time per scan, accuracy, recall of the approximate search, memory."""
    from poleimage.evaluation.scale import bench_map_scale
    from poleimage.matching.large import AnnConfig
    from poleimage.sim import load_dataset

    _writable_file(json_path, "--json")
    with _errors():
        res = bench_map_scale(
            load_dataset(data),
            poles,
            queries,
            every,
            AnnConfig(m=hnsw_m, ef_search=ef_search),
            progress=lambda m: console.print(m, highlight=False),
        )
    out.print_json(data=res)
    _write_json(json_path, res)


@bench_app.command("train")
def bench_train(
    data: Annotated[Path | None, typer.Option("--data", help="data set to track poles in")] = None,
    obs_path: Annotated[Path | None, typer.Option("--obs", help="observations file (from collect)")] = None,
    epochs: Annotated[int, typer.Option(min=1, help="epochs to time")] = 3,
    threads: Annotated[int, typer.Option(min=1, help="torch threads")] = 2,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the figures as JSON")] = None,
) -> None:
    """Time the epochs of ``poleimage train`` (default settings) and report this process's peak memory."""
    import resource
    import statistics
    import tempfile

    from poleimage.training.trainer import TrainConfig
    from poleimage.training.trainer import train as run_training

    _writable_file(json_path, "--json")
    with _errors():
        obs = _observations(data, obs_path, 1)
        rss_data = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        with tempfile.TemporaryDirectory(prefix="poleimage-train-") as tmp, _progress("epochs") as update:
            best = run_training(
                obs, tmp, TrainConfig(epochs=epochs, threads=threads), progress=lambda d, t, _m: update(d, t)
            )
    seconds = [e["seconds"] for e in best["history"]]
    res = {
        "observations": len(obs),
        "epochs": len(seconds),
        "epoch_seconds": seconds,
        "epoch_median_s": statistics.median(seconds),
        "threads": threads,
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "peak_rss_before_training_bytes": rss_data,
    }
    out.print_json(data=res)
    _write_json(json_path, res)


@app.command("show-images")
def show_images(
    obs_path: Annotated[Path, typer.Option("--obs", help="observations file (from collect)")],
    png: Annotated[Path, typer.Option("--out", help="PNG to write")],
    poles: Annotated[int, typer.Option(min=1, help="poles to show")] = 4,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """Draw Pole-Images of a few poles seen in two sessions: one scan and the pass image of each."""
    from poleimage.descriptor.figures import draw_pole_images
    from poleimage.training.tracking import Observations, track_gallery

    _writable_file(png, "--out")
    with _errors():
        rows = track_gallery(Observations.load(obs_path), poles, seed)
        if not rows:
            _fail(f"{obs_path}: no pole is tracked in two sessions with ground truth")
        draw_pole_images(rows, png)
    out.print(f"wrote {png}")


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
        _fail("an admin key is needed: --key or POLEIMAGE_KEY")
    with _errors():
        cal = Client(server, key).calibrate(false_alarm_rate)
    th = cal["thresholds"]
    out.print(
        f"calibration {cal['id']} for {cal['encoder_version']}: threshold {th['overall']:.4f} "
        f"(false-alarm rate {cal['false_alarm_rate']}, {cal['observations']} observations; "
        f"by range {th['by_range']}, {len(th['per_pole'])} poles with their own)"
    )
    _write_json(json_out, cal)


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
        _fail("a robot key is needed: --key or POLEIMAGE_KEY")
    _writable_file(json_out, "--json")
    prior = None if prior_sigma_m is None else (prior_sigma_m, prior_sigma_deg)
    if prior is None and folder.is_dir() and (folder / "poses.txt").exists():
        console.print(
            f"{folder}/poses.txt is not sent as pose priors: give --prior-sigma-m to send it (the poses must "
            "be in the map's frame); the service poses the scans by the map alone",
            highlight=False,
            soft_wrap=True,
        )
    when = None if start is None else (start if start.tzinfo else start.replace(tzinfo=UTC))
    try:
        with _errors(), _progress("uploading") as tick:
            report = upload_session(
                Client(server, key, timeout_s=120.0),
                folder,
                robot,
                session,
                prior=prior,
                start=when,
                workers=workers,
                journal=journal,
                progress=tick,
                topic=topic,
            )
    except KeyboardInterrupt:
        _fail("interrupted; run the same command again to send the rest")
    for frame, message in sorted(report.failed.items()):
        console.print(f"[yellow]frame {frame} refused:[/yellow] {message}", highlight=False, soft_wrap=True)
    out.print(
        f"{report.sent} sent ({report.replayed} already on the server), {report.skipped} done before, "
        f"{len(report.failed)} refused, of {report.frames}; {report.poles_detected} poles detected, "
        f"{report.poles_identified} identified as mapped poles, {report.poles_candidate} candidates (not "
        f"mapped yet), {report.changes_proposed} changes proposed"
    )
    _write_json(json_out, {**dataclasses.asdict(report), "complete": report.complete})
    if report.aborted:
        _fail(f"stopped: {report.aborted}; run the same command again to resume")
    if report.failed:
        raise typer.Exit(1)


if __name__ == "__main__":  # pragma: no cover
    app()
