"""`poleimage detect`: the poles of scans, as the service detects them."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

if TYPE_CHECKING:
    pass

from poleimage.cli.common import SensorChoice, errors, out, writable_file, write_json
from poleimage.cli.groups import app


@app.command()
def detect(
    scans: Annotated[list[Path], typer.Argument(help="scan files (any format the service reads)")],
    sensor: Annotated[
        SensorChoice | None, typer.Option(help="the sensor (poleimage.sensors); default: told")
    ] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the poles as JSON")] = None,
) -> None:
    """Detect the poles in scans as the service does (its reader, its pipeline and settings, its names);
    print them (sensor frame, metres) or write them as JSON: {file: [detection, ...]}."""
    from poleimage.descriptor.encoder import Encoder
    from poleimage.io.formats import read_scan_bytes
    from poleimage.pipeline import ScanPipeline

    writable_file(json_path, "--json")
    result = {}
    with errors():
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
        write_json(json_path, result)
