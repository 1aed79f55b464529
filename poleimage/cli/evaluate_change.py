"""`poleimage eval ...` of the change evidence: the change scorer, descriptor drift, the evidence where
both saw, the semi-real cases."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, cast

import typer
from rich.table import Table

if TYPE_CHECKING:
    pass

from poleimage.cli.common import (
    console,
    errors,
    fail,
    out,
    progress,
    replayed,
    scorer_table,
    writable_file,
    write_json,
)
from poleimage.cli.groups import eval_app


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

    writable_file(json_path, "--json")
    writable_file(roc, "--roc")
    with errors():
        scorer = RegionScorer.load(scorer_path) if scorer_path else RegionScorer.default()
        passes = replayed(data, "replaying the city")
        res = measure(passes, {scorer.version: scorer, "volume": VolumeScorer()})
        if roc is not None:
            m = next(iter(res.values()))
            title = f"{data.name}: {m.changed} changed, {m.unchanged} unchanged passes"
            roc_png({name: v.scores for name, v in res.items()}, roc, title)
            console.print(f"wrote {roc}")
    out.print(f"{scorer.version} against the largest region's volume, {len(passes)} passes", soft_wrap=True)
    out.print(scorer_table(data.name, res))
    write_json(json_path, {k: v.to_json() for k, v in res.items()})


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

    writable_file(json_path, "--json")
    with errors():
        ds = load_dataset(data)
        if not ds.simulated:
            fail(f"{data}: drift needs the simulator's changes; this is not a simulated data set")
        enc = Encoder.load(model)
        res = drift_separation(Observations.load(obs_path), ds.changes, enc)
    out.print(
        f"{res.pairs} pole-session pairs, {res.changed} changed: ROC AUC {res.auc:.3f}; recall "
        + ", ".join(f"{v:.2f} at {r:.0%} false alarms" for r, v in res.recall_at.items())
    )
    write_json(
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
        fail(f"--labels must be 'segmenter' or 'true', not {labels!r}")
    source = cast(LabelSource, labels)
    writable_file(json_path, "--json")
    writable_file(roc, "--roc")
    with errors():
        ds = load_dataset(data)
        if not ds.simulated:
            fail(f"{data}: evidence needs the simulator's changes; this is not a simulated data set")
        with progress("voting") as update:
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
    write_json(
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

    writable_file(json_path, "--json")
    with errors():
        ds = load_dataset(data)
        if len(ds.sessions) != 1 or not ds.sessions[0].poles:
            fail(f"{data}: one sequence with its poles_gt.csv is needed")
        s = ds.sessions[0]
        at = {f: i for i, f in enumerate(s.frames)}
        try:
            frames = [[int(v) for v in arg.split(",")] for arg in (reference, observed)]
        except ValueError:
            fail("--reference and --observed take frame numbers, comma-separated")
        missing = [f for part in frames for f in part if f not in at]
        if missing:
            fail(f"{data}: no frames {missing} (it has {s.frames})")
        ref, obs = ([(s.scan(at[f]).points, s.poses[at[f]]) for f in part] for part in frames)
        poles = np.array([(p.x, p.y) for p in s.poles], np.float64)
        with progress("cases") as update:
            rep = semireal_cases(ref, obs, ScanPipeline(Encoder.load(None)), poles, progress=update)
    out.print(
        f"{rep.found} of {rep.cases} boxes found; the same passes without a box raised "
        f"{rep.unchanged_proposals} proposals ({rep.poles_compared} poles compared); "
        f"{rep.false_with_box} other proposals beside the boxes"
    )
    for name, (n, f) in rep.by_box.items():
        out.print(f"  {name}: {f} of {n}")
    write_json(json_path, {**rep.__dict__, "by_box": {k: list(v) for k, v in rep.by_box.items()}})
