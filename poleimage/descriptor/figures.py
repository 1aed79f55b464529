"""Pictures of Pole-Images: a pole's surroundings as the descriptor sees them, from arrays (what to show is
the caller's: ``poleimage.training.tracking.track_gallery`` picks tracked poles)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from poleimage.descriptor.image import PoleImageConfig


def draw_pole_images(
    rows: list[tuple[str, list[tuple[str, npt.NDArray[np.uint8]]]]],
    path: str | Path,
    config: PoleImageConfig | None = None,
    dpi: int = 110,
) -> Path:
    """Draw rows of labelled Pole-Images into the PNG ``path`` (bearing across, height up); returns it.

    rows: (row title, [(panel title, (rows, cols) image), ...]).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = config or PoleImageConfig()
    n_cols = max(len(panels) for _, panels in rows)
    fig, axes = plt.subplots(len(rows), n_cols, figsize=(4.2 * n_cols, 1.35 * len(rows) + 0.4), squeeze=False)
    extent = (0.0, 360.0, cfg.min_height_m, cfg.max_height_m)
    for r, (title, panels) in enumerate(rows):
        for c in range(n_cols):
            ax = axes[r][c]
            if c >= len(panels):
                ax.axis("off")
                continue
            label, img = panels[c]
            ax.imshow(img, origin="lower", cmap="Greys", vmin=0, vmax=1, aspect="auto", extent=extent)
            ax.set_title(f"{title}: {label}" if c == 0 else label, fontsize=8, loc="left")
            ax.set_xticks([0, 90, 180, 270, 360] if r == len(rows) - 1 else [])
            ax.set_yticks([cfg.min_height_m, 2.0, cfg.max_height_m] if c == 0 else [])
            ax.tick_params(labelsize=7)
    axes[-1][0].set_xlabel("bearing around the pole, degrees", fontsize=8)
    axes[-1][0].set_ylabel("height, m", fontsize=8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
