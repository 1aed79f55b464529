"""What every command shares: the consoles, failing with a message and exit code 2, progress bars, JSON
output, and the readers of options several commands take."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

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
    from poleimage.training.change_scorer import ReplayedPass, ScorerMeasure
    from poleimage.training.tracking import Observations


console = Console(stderr=True)


out = Console()


class SensorChoice(StrEnum):
    """The sensors of ``poleimage.sensors.PROFILES``, for the commands' ``--sensor``."""

    hdl64e = "HDL-64E"
    hdl32e = "HDL-32E"
    vlp16 = "VLP-16"
    vlp32c = "VLP-32C"
    vls128 = "VLS-128"
    os1_64 = "OS1-64"
    os1_128 = "OS1-128"
    xt32 = "XT32"


def fail(message: str) -> NoReturn:
    console.print(f"[red]error:[/red] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


@contextmanager
def errors() -> Iterator[None]:
    try:
        yield
    except PoleImageError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"{exc.filename or ''}: {exc.strerror or exc}")


def writable_file(path: Path | None, what: str) -> None:
    """Fail now, not after a long run, when ``path`` cannot be written."""
    if path is not None and not path.parent.is_dir():
        fail(f"{what} {path}: folder {path.parent} does not exist")


@contextmanager
def progress(label: str) -> Iterator[Callable[[int, int], None]]:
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


def write_json(path: Path | None, payload: object) -> None:
    if path is not None:
        path.write_text(json.dumps(payload, indent=2) + "\n")
        console.print(f"wrote {path}")


def parse_change_kinds(text: str) -> tuple[str, ...]:
    from poleimage.sim.config import ALL_CHANGE_KINDS, CHANGE_KINDS

    if text == "basic":
        return CHANGE_KINDS
    if text == "all":
        return ALL_CHANGE_KINDS
    kinds = tuple(k.strip() for k in text.split(",") if k.strip())
    unknown = [k for k in kinds if k not in ALL_CHANGE_KINDS]
    if unknown or not kinds:
        what = f"no such kind: {', '.join(unknown)}" if unknown else "no kind given"
        fail(f"--change-kinds: {what}; give 'basic', 'all' or some of " + ", ".join(ALL_CHANGE_KINDS))
    return kinds


def observations_of(
    data: Path | None,
    obs_path: Path | None,
    every: int,
    all_returns: bool = False,
    sensor: str | None = None,
) -> Observations:
    """Observations from a file (``--obs``), or tracked now in the data set (``--data``, its scans read as
    ``sensor``'s where given, else as the data set's own); their Pole-Images from the static returns, or
    from every return with ``all_returns``."""
    from poleimage.segmentation import SegmentationConfig
    from poleimage.sim import load_dataset
    from poleimage.training.tracking import Observations, TrackingConfig, collect

    if obs_path is not None and obs_path.exists():
        return Observations.load(obs_path)
    if data is None:
        fail("give --data (a data set folder) or --obs (an observations file that exists)")
    with progress("tracking poles") as update:
        cfg = TrackingConfig(segmented=not all_returns, segmentation=SegmentationConfig(sensor=sensor))
        obs = collect(load_dataset(data), cfg, every=every, progress=update)
    if obs_path is not None:
        obs.save(obs_path)
        console.print(f"wrote {obs_path}")
    return obs


def scorer_table(title: str, measures: Mapping[str, ScorerMeasure]) -> Table:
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


def replayed(data: Path, label: str) -> list[ReplayedPass]:
    from poleimage.descriptor.encoder import Encoder
    from poleimage.pipeline import ScanPipeline
    from poleimage.sim import load_dataset
    from poleimage.training.change_scorer import replay

    ds = load_dataset(data)
    if not ds.simulated:
        fail(f"{data}: the change scorer needs the simulator's changes; this is not a simulated data set")
    pipeline = ScanPipeline(Encoder.load(None))
    with progress(label) as update:
        return replay(ds, pipeline, progress=lambda stage, done, total: update(done, total))
