"""`poleimage bench ...`: the speed benchmarks of the science; the figures go into README.md."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

if TYPE_CHECKING:
    pass

from poleimage.cli.common import (
    SensorChoice,
    console,
    errors,
    fail,
    observations_of,
    out,
    progress,
    writable_file,
    write_json,
)
from poleimage.cli.groups import bench_app


@bench_app.command("sim")
def bench_sim(
    scans: Annotated[int, typer.Option(min=1, help="scans to time")] = 50,
    sensor: Annotated[
        SensorChoice, typer.Option(help="the sensor (poleimage.sensors)")
    ] = SensorChoice.hdl64e,
    threads: Annotated[int, typer.Option(min=0, help="ray-casting threads (1 = one core, 0 = all)")] = 1,
    seed: Annotated[int, typer.Option()] = 0,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the timings as JSON")] = None,
) -> None:
    """Time the simulation of single scans (ray casting, noise, labels) in the default city."""
    writable_file(json_path, "--json")
    from poleimage.evaluation.speed import bench_sim_scans

    with errors(), progress("timing scans") as update:
        res = bench_sim_scans(
            n_scans=scans, sensor=sensor.value, nthreads=threads, seed=seed, progress=update
        )
    out.print(
        f"{res['sensor']}: median {res['median_ms']:.1f} ms, p90 {res['p90_ms']:.1f} ms per scan "
        f"({res['median_points']:.0f} points, {res['triangles']} triangles, {threads} thread(s)); "
        f"scene built in {res['scene_build_s']:.1f} s"
    )
    write_json(json_path, res)


@bench_app.command("detect")
def bench_detect(
    data: Annotated[Path, typer.Option("--data", help="a KITTI-layout folder or simulated data set")],
    scans: Annotated[int, typer.Option(min=1, help="scans to time (cycled if the data has fewer)")] = 50,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the timings as JSON")] = None,
) -> None:
    """Time pole detection per scan (ground, grid, refinement), single-threaded."""
    from poleimage.evaluation.speed import bench_detect_scans
    from poleimage.sim import load_dataset

    writable_file(json_path, "--json")
    with errors(), progress("timing scans") as update:
        res = bench_detect_scans(load_dataset(data), n_scans=scans, progress=update)
    out.print(
        f"detect_poles: median {res['median_ms']:.1f} ms, p90 {res['p90_ms']:.1f} ms per scan "
        f"({res['median_points']:.0f} points, {res['scans']} scans of {data})"
    )
    write_json(json_path, res)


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

    writable_file(json_path, "--json")
    with errors(), progress("timing scans") as update:
        res = bench_evidence_scans(load_dataset(data), n_scans=scans, progress=update)
    out.print(
        f"evidence: median {res['median_ms']:.1f} ms per scan (view {res['view_median_ms']:.1f} ms, "
        f"{res['per_pole_median_ms']:.1f} ms per pole, {res['median_poles']:.0f} poles), {res['scans']} scans"
    )
    write_json(json_path, res)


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

    writable_file(json_path, "--json")
    with errors(), progress("timing scans") as update:
        res = bench_encode_scans(load_dataset(data), None if model is None else str(model), scans, update)
    out.print(
        f"encode: median {res['encode_median_ms']:.1f} ms, p90 {res['encode_p90_ms']:.1f} ms per scan "
        f"({res['median_poles']:.0f} poles, at most {res['max_poles']}); "
        f"images {res['image_median_ms']:.1f} ms; {res['parameters']} parameters"
    )
    write_json(json_path, res)


@bench_app.command("pipeline")
def bench_pipeline(
    data: Annotated[Path, typer.Option("--data", help="a KITTI-layout folder or simulated data set")],
    model: Annotated[Path | None, typer.Option(help="checkpoint (default: the bundled model)")] = None,
    scans: Annotated[int, typer.Option(min=1, help="scans to time, spread over the data")] = 50,
    window: Annotated[
        int,
        typer.Option(
            min=1,
            help="give each scan the scans before it, this many in all, with the data set's poses as the "
            "odometry (a sparse sensor's poles are then found in the window, as in the service)",
        ),
    ] = 1,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the timings as JSON")] = None,
    outputs: Annotated[
        Path | None,
        typer.Option(
            "--outputs",
            help="write what the pipeline made of the timed scans (.npz), for `poleimage bench same` to "
            "compare with another version's",
        ),
    ] = None,
) -> None:
    """Time one scan stage by stage on one thread: read, segment, ground, detect, image, encode, identify
    (with a pose prior, against the data set's surveyed poles)."""
    from poleimage.evaluation.speed import bench_pipeline as run
    from poleimage.pipeline import PIPELINE_STAGES

    writable_file(json_path, "--json")
    writable_file(outputs, "--outputs")
    with errors(), progress("timing scans") as update:
        from poleimage.sim import load_dataset

        res = run(
            load_dataset(data),
            None if model is None else str(model),
            scans,
            progress=update,
            window=window,
            outputs=outputs,
        )
    table = Table("stage", "median ms", "p90 ms")
    for stage in ("read", *PIPELINE_STAGES, "identify", "total"):
        table.add_row(stage, f"{res[f'{stage}_median_ms']:.1f}", f"{res[f'{stage}_p90_ms']:.1f}")
    out.print(table)
    out.print(
        f"{res['scans']} scans, median {res['median_points']:.0f} points, {res['median_poles']:.0f} poles; "
        f"{res['identified_share']:.2f} of detections identified among {res['map_poles']} map poles; "
        f"{res['windowed_scans']} found in windows of up to {res['window']} scans"
    )
    write_json(json_path, res)


@bench_app.command("same")
def bench_same(
    first: Annotated[Path, typer.Argument(help="a `bench pipeline --outputs` file")],
    second: Annotated[Path, typer.Argument(help="another, of the same scans")],
) -> None:
    """Whether two versions of the code made the same of the same scans, to the bit: every pole, Pole-Image,
    descriptor, label, lean, plan and sight of two `bench pipeline --outputs` files. Exit code 1 where
    anything differs (the names of what differs are printed), 0 where nothing does."""
    import numpy as np

    from poleimage.evaluation.speed import differing_outputs

    loaded = []
    for path in (first, second):
        try:
            with np.load(path, allow_pickle=False) as z:
                loaded.append({k: z[k] for k in z.files})
        except (OSError, ValueError) as e:
            fail(f"{path}: not a `bench pipeline --outputs` file ({e})")
    differ = differing_outputs(*loaded)
    if differ:
        every = len(set(loaded[0]) | set(loaded[1]))
        out.print(f"{len(differ)} of {every} outputs differ, first: {', '.join(differ[:10])}")
        raise typer.Exit(1)
    out.print(f"the same to the bit: {len(loaded[0])} outputs")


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

    writable_file(json_path, "--json")
    with errors():
        res = bench_map_scale(
            load_dataset(data),
            poles,
            queries,
            every,
            AnnConfig(m=hnsw_m, ef_search=ef_search),
            progress=lambda m: console.print(m, highlight=False),
        )
    out.print_json(data=res)
    write_json(json_path, res)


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

    writable_file(json_path, "--json")
    with errors():
        obs = observations_of(data, obs_path, 1)
        rss_data = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        with tempfile.TemporaryDirectory(prefix="poleimage-train-") as tmp, progress("epochs") as update:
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
    write_json(json_path, res)
