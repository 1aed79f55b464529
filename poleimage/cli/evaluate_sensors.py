"""`poleimage eval sensors`: the same town seen by each sensor profile, detection and retrieval per sensor."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from poleimage.cli.common import SensorChoice, errors, fail, out, writable_file, write_json
from poleimage.cli.groups import eval_app


@eval_app.command("sensors")
def eval_sensors(
    out_dir: Annotated[Path, typer.Option("--out", help="the towns, a folder per sensor (made if missing)")],
    sensor: Annotated[
        list[SensorChoice] | None, typer.Option(help="the sensors (repeatable; default: every profile)")
    ] = None,
    size: Annotated[str, typer.Option(help="the towns' size: small, default or tiny")] = "small",
    seed: Annotated[int, typer.Option(min=0, help="the towns' seed (one town, every sensor)")] = 101,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the scores as JSON")] = None,
) -> None:
    """Simulate one town per sensor (same seed: same streets, poles and drives) where not there yet, and score
    each: pole detection within 20 m, and Recall@1 of the encoder and of IRIS across sessions."""
    from poleimage.evaluation.sensors import Size, evaluate_sensors

    if size not in ("default", "small", "tiny"):
        fail(f"--size must be default, small or tiny, not {size!r}")
    town: Size = size  # type: ignore[assignment]
    writable_file(json_path, "--json")
    names = [s.value for s in (sensor or list(SensorChoice))]
    with errors():
        report = evaluate_sensors(
            out_dir, names, town, seed, progress=lambda n: out.print(f"{n}...", highlight=False)
        )
    table = Table(
        title=f"every sensor on the {size} town of seed {seed}: detection of the poles within 20 m "
        "(precision, recall, median ms a scan) and Recall@1 across sessions"
    )
    cols = ("sensor", "scans", "poles", "P", "R", "ms", "queries", "R@1 CL", "R@1 IRIS")
    for col in cols:
        table.add_column(col, justify="left" if col == "sensor" else "right", no_wrap=True)
    for s in report.sensors:
        d = s.detection
        table.add_row(
            s.sensor,
            str(d.scans),
            str(d.overall.gt),
            f"{d.overall.precision:.3f}",
            f"{d.overall.recall:.3f}",
            f"{d.median_ms:.0f}",
            str(s.queries),
            f"{s.recall_at_1.get('CL', float('nan')):.3f}",
            f"{s.recall_at_1.get('IRIS', float('nan')):.3f}",
        )
    out.print(table)
    if report.cross:
        out.print(f"map from {report.map_sensor}, queries from another sensor: Recall@1", highlight=False)
        for name, r in report.cross.items():
            out.print(f"  {name}: CL {r['CL']:.3f}, IRIS {r['IRIS']:.3f}", highlight=False)
    write_json(json_path, report.to_json())
