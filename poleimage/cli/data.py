"""`poleimage collect` and `show-images`: poles tracked across scans, their Pole-Images drawn."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    pass

from poleimage.cli.common import errors, fail, observations_of, out, writable_file
from poleimage.cli.groups import app


@app.command("collect")
def collect_cmd(
    data: Annotated[
        Path, typer.Option("--data", help="a simulated data set or KITTI-layout folder with poses")
    ],
    obs_path: Annotated[Path, typer.Option("--out", help="observations file to write (.npz)")],
    every: Annotated[int, typer.Option(min=1, help="use every k-th scan")] = 1,
    all_returns: Annotated[
        bool, typer.Option(help="draw the Pole-Images from every return (no segmentation), as before")
    ] = False,
) -> None:
    """Track poles across the scans of each session and save their Pole-Images (training and evaluation),
    drawn from the returns the segmenter calls static."""
    writable_file(obs_path, "--out")
    with errors():
        if obs_path.exists():
            obs_path.unlink()
        obs = observations_of(data, obs_path, every, all_returns)
    out.print(f"{len(obs)} observations of {obs.n_tracks} tracks in {len(obs.sessions)} session(s)")


@app.command("show-images")
def show_images(
    obs_path: Annotated[Path, typer.Option("--obs", help="observations file (from collect)")],
    png: Annotated[Path, typer.Option("--out", help="PNG to write")],
    poles: Annotated[int, typer.Option(min=1, help="poles to show")] = 4,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """Draw Pole-Images of a few poles seen in two sessions: one scan and the pass image of each."""
    from poleimage.descriptor.figures import draw_pole_images
    from poleimage.training.tracking import Observations, track_gallery

    writable_file(png, "--out")
    with errors():
        rows = track_gallery(Observations.load(obs_path), poles, seed)
        if not rows:
            fail(f"{obs_path}: no pole is tracked in two sessions with ground truth")
        draw_pole_images(rows, png)
    out.print(f"wrote {png}")
