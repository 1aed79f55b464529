"""Pictures of Pole-Images: a pole's surroundings as the descriptor sees them, per scan and per pass."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from poleimage.descriptor.image import PoleImageConfig
from poleimage.training.tracking import Observations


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


def track_gallery(
    obs: Observations, n_poles: int = 4, seed: int = 0
) -> list[tuple[str, list[tuple[str, npt.NDArray[np.uint8]]]]]:
    """For ``n_poles`` ground-truth poles seen in two sessions: one single-scan image and the pass image of
    each session (the rows of ``draw_pole_images``)."""
    rng = np.random.default_rng(seed)
    by_pole: dict[int, dict[int, int]] = {}
    for t in range(obs.n_tracks):
        g, s = int(obs.track_gt[t]), int(obs.track_session[t])
        if g >= 0 and obs.track_count[t] >= 3:
            by_pole.setdefault(g, {}).setdefault(s, t)
    poles = [g for g, ss in by_pole.items() if len(ss) >= 2]
    rows = []
    for g in rng.permutation(poles)[:n_poles]:
        (s_a, t_a), (s_b, t_b) = sorted(by_pole[int(g)].items())[:2]
        panels = []
        for s, t in ((s_a, t_a), (s_b, t_b)):
            o = obs.by_track[t]
            k = int(o[np.argmin(np.abs(obs.obs_range[o] - 8.0))])
            name = obs.sessions[s]
            panels.append((f"{name}, one scan at {obs.obs_range[k]:.0f} m", obs.obs_images[k]))
            panels.append((f"{name}, pass ({obs.track_count[t]} scans)", obs.track_images[t]))
        rows.append((f"pole {int(g)}", panels))
    return rows
