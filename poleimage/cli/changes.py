"""`poleimage changes`: two drives compared without a service, by the service's change policy."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

if TYPE_CHECKING:
    pass

from poleimage.cli.common import errors, fail, out, progress, writable_file, write_json
from poleimage.cli.groups import app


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

    writable_file(json_path, "--json")
    with errors():
        thresholds = None
        if calibration is not None:
            try:
                doc = json.loads(calibration.read_text())
                doc = doc.get("thresholds", {}).get("evidence", doc) if "thresholds" in doc else doc
                thresholds = Thresholds.from_json(doc)
            except (ValueError, KeyError, TypeError, AttributeError) as e:
                fail(f"--calibration {calibration}: not a calibration with evidence thresholds ({e})")
            scorer = RegionScorer.default().version
            if doc.get("scorer", "volume") != scorer:
                fail(
                    f"--calibration {calibration}: thresholds set on {doc.get('scorer', 'volume')} scores; "
                    f"this version scores with {scorer}: calibrate again"
                )
        ref, obs = (load_dataset(p) for p in (reference, observed))
        if len(ref.sessions) != 1 or len(obs.sessions) != 1:
            fail("REF_DIR and OBS_DIR must each be one drive (velodyne/ and poses.txt)")
        pipeline = ScanPipeline(Encoder.load(None))
        with progress("comparing drives") as update:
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
    write_json(json_path, res.to_json())
