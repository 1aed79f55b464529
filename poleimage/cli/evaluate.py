"""`poleimage eval ...`: the measurements of the science."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, cast

import typer
from rich.table import Table

if TYPE_CHECKING:
    from poleimage.evaluation.retrieval import Method

from poleimage.cli.common import (
    SensorChoice,
    console,
    errors,
    fail,
    observations_of,
    out,
    progress,
    replayed,
    scorer_table,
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
    json_path: Annotated[Path | None, typer.Option("--json", help="write the report as JSON")] = None,
) -> None:
    """Score pole detection: precision, recall and axis error, overall, by range and by kind."""
    from poleimage.evaluation.detection import RANGE_KEYS, evaluate_detection
    from poleimage.sim import load_dataset

    writable_file(json_path, "--json")
    with errors(), progress("detecting") as update:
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
    write_json(json_path, report.to_json())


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
        obs = observations_of(data, obs_path, every, all_returns)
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
