"""`poleimage sim` and `preview`: a simulated multi-session city and its top view."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import typer

if TYPE_CHECKING:
    pass

from poleimage.cli.common import (
    SensorChoice,
    errors,
    fail,
    out,
    parse_change_kinds,
    progress,
    writable_file,
    write_json,
)
from poleimage.cli.groups import app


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
    sensor: Annotated[SensorChoice | None, typer.Option(help="the sensor (poleimage.sensors)")] = None,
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
        fail(f"--size must be default, small or tiny, not {size!r}")
    writable_file(preview, "--preview")
    writable_file(json_path, "--json")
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
            data["changes"]["kinds"] = parse_change_kinds(change_kinds)
        if sensor is not None:
            data["sensor"]["model"] = sensor.value
        if narrow_streets is not None:
            data["city"]["narrow_street_p"] = narrow_streets
        cfg = SimConfig.model_validate(data)
    except ValidationError as exc:
        fail(f"invalid simulator settings:\n{exc}")
    t0 = time.perf_counter()
    with errors(), progress("simulating scans") as update:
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
    with errors():
        if preview is not None:
            from poleimage.sim.preview import draw_preview

            draw_preview(ds, preview)
            out.print(f"preview: {preview}")
        write_json(json_path, summary)


@app.command("preview")
def preview_cmd(
    data: Annotated[Path, typer.Argument(help="a simulated data-set folder")],
    png: Annotated[Path, typer.Argument(help="the PNG to write")],
) -> None:
    """Draw the top view of a simulated data set: poles by kind, drives, changes."""
    from poleimage.sim import load_dataset
    from poleimage.sim.preview import draw_preview

    with errors():
        ds = load_dataset(data)
        draw_preview(ds, png)
    out.print(f"preview: {png}")
