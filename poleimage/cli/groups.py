"""The `poleimage` command's groups (the Typer apps) and its callback; each module of the package adds its
commands."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    pass


app = typer.Typer(
    help="Pole-Image: pole-anchored LiDAR descriptors for fleet map maintenance.", no_args_is_help=True
)
eval_app = typer.Typer(
    help="Measure: realism, detection, retrieval, the service end to end.", no_args_is_help=True
)
bench_app = typer.Typer(help="Speed benchmarks; the figures go into README.md.", no_args_is_help=True)
app.add_typer(eval_app, name="eval")
app.add_typer(bench_app, name="bench")
train_app = typer.Typer(
    help="Train the encoder (options below, no sub-command) or the segmenter (`train segmenter`).",
    invoke_without_command=True,
)
app.add_typer(train_app, name="train")


@app.callback()
def _main(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="log progress details")] = False,
) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
