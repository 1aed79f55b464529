"""`poleimage train`: the encoder (no sub-command), the segmenter, the change scorer."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    pass

from poleimage.cli.common import (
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
from poleimage.cli.groups import train_app


class LossChoice(StrEnum):
    contrastive = "contrastive"
    supervised = "supervised"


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
    link_sensors: Annotated[
        bool,
        typer.Option(
            help="the --obs files are one world seen by different sensors on the same drives (one "
            "simulation per sensor): one label for the tracks of a drive at one place"
        ),
    ] = False,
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
        fail("--out is required: the run folder of the encoder's training (or: poleimage train segmenter)")
    from poleimage.descriptor.model import EncoderConfig, IrisEncoder
    from poleimage.training.trainer import TrainConfig
    from poleimage.training.trainer import train as run_training

    writable_file(json_path, "--json")
    if link_sensors and len(obs_path or []) < 2:
        fail("--link-sensors needs two or more --obs files, one per sensor of the same drives")
    cfg = TrainConfig(
        loss=loss.value,
        epochs=epochs,
        views=views,
        batch_tracks=batch_tracks,
        hard_negatives=hard_negatives,
        link_sessions=link_sessions,
        link_sensors=link_sensors,
        seed=seed,
    )
    model_config = EncoderConfig()
    if channels is not None:
        try:
            model_config = EncoderConfig(channels=tuple(int(c) for c in channels.split(",")))
            IrisEncoder(model_config)
        except (ValueError, AssertionError):
            fail(f"--channels must be {len(model_config.pools)} positive integers, not {channels!r}")
    with errors():
        out_dir.mkdir(parents=True, exist_ok=True)
        if obs_path and len(obs_path) > 1:
            from poleimage.training.tracking import Observations

            obs = Observations.concat([Observations.load(p) for p in obs_path], same_world=link_sensors)
        else:
            obs = observations_of(data, obs_path[0] if obs_path else out_dir / "observations.npz", every)
        with progress("training") as update:
            best = run_training(
                obs, out_dir, cfg, model_config, resume=resume, progress=lambda d, t, _m: update(d, t)
            )
    h = best["history"]
    out.print(
        f"best epoch {best['epoch']} of {len(h)}: validation Recall@1 {best['metrics']['val_recall1']:.3f}, "
        f"{sum(e['seconds'] for e in h):.0f} s in all; wrote {out_dir / 'best.pt'}"
    )
    write_json(json_path, {k: best[k] for k in ("training", "data", "history", "epoch", "metrics")})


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
    lr: Annotated[
        float, typer.Option(min=1e-6, help="Adam's peak learning rate (one cycle: up over 10 %, then down)")
    ] = 2e-3,
    init: Annotated[
        Path | None,
        typer.Option(
            "--init",
            help="start from this segmenter's weights (fine-tuning); --channels and --roughness must be its",
        ),
    ] = None,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="write the best checkpoint's metrics")
    ] = None,
) -> None:
    """Train the range-image segmenter (static, vehicle, person, foliage) on labelled scans."""
    from poleimage.descriptor.encoder import weights_version
    from poleimage.segmentation.classes import CLASS_NAMES
    from poleimage.segmentation.model import SegmenterConfig
    from poleimage.segmentation.segmenter import read_network
    from poleimage.training.segmenter import SegmenterTrainConfig, labelled_scans, train_segmenter

    writable_file(json_path, "--json")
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
        lr=lr,
    )
    with errors():
        start, start_meta = None, {}
        if init is not None:
            start = read_network(init)[0]
            start_meta = {"init": str(init), "init_version": weights_version(start, "segmenter")}
        train_scans = labelled_scans(data, every)
        val_scans = labelled_scans(val or [], val_every)
        with progress("training the segmenter") as update:
            best = train_segmenter(
                train_scans,
                val_scans,
                out_dir,
                cfg,
                SegmenterConfig(roughness=roughness, channels=levels),
                progress=update,
                data={
                    "train": [str(p) for p in data],
                    "val": [str(p) for p in val or []],
                    "every": every,
                    **start_meta,
                },
                init=start,
            )
    h = best["history"]
    ious = ", ".join(f"{n} {v:.3f}" for n, v in zip(CLASS_NAMES, best["metrics"]["val_iou"], strict=True))
    out.print(
        f"best epoch {best['epoch']} of {len(h)}: validation IoU {ious}; "
        f"{sum(e['seconds'] for e in h):.0f} s in all; wrote {out_dir / 'best.pt'}"
    )
    write_json(json_path, {k: best[k] for k in ("training", "data", "history", "epoch", "metrics")})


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

    writable_file(out_path, "--out")
    writable_file(json_path, "--json")
    with errors():
        passes = replayed(data, "replaying the city")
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
    out.print(scorer_table("on the training city", res))
    out.print("weights (per SD): " + ", ".join(f"{n} {w:+.2f}" for n, w in scorer.explain()[:6]))
    write_json(json_path, {"scorer": scorer.to_json(), "measures": {k: v.to_json() for k, v in res.items()}})
