"""Top view of a simulated data set: streets, buildings, poles by kind, the drives and the changes."""

from __future__ import annotations

from pathlib import Path

from poleimage.sim.dataset import Dataset, GTPole

POLE_STYLE = {  # kind: (marker, colour)
    "streetlight": ("o", "#f2a900"),
    "utility": ("s", "#8c564b"),
    "sign": ("^", "#1f77b4"),
    "traffic_light": ("D", "#d62728"),
    "bollard": (".", "#7f7f7f"),
    "tree": ("o", "#2ca02c"),
}
CHANGE_STYLE = {
    "object_added": ("P", "#e41a1c"),
    "object_removed": ("X", "#e41a1c"),
    "object_moved": (">", "#e41a1c"),
    "pole_removed": ("x", "#984ea3"),
    "pole_added": ("+", "#984ea3"),
}
SESSION_COLOURS = ["#000000", "#377eb8", "#ff7f00", "#4daf4a", "#f781bf", "#a65628", "#999999"]


def draw_preview(ds: Dataset, path: str | Path, dpi: int = 130) -> Path:
    """Draw the top view of ``ds`` into the PNG ``path``; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    city = ds.meta.get("city", {})
    assert isinstance(city, dict)
    xmin, ymin, xmax, ymax = city.get("extent", [0, 0, 100, 100])
    width = xmax - xmin
    height = ymax - ymin
    scale = 10.0 / max(width, height)
    fig, ax = plt.subplots(figsize=(max(6.0, width * scale) + 2.5, max(6.0, height * scale)))
    ax.add_patch(Rectangle((xmin, ymin), width, height, color="#e8efe0", zorder=0))
    for st in city.get("streets", []):
        hw, sw = st["half_width"], st["sidewalk_width"]
        for w, colour in ((hw + sw, "#d9d9d9"), (hw, "#9e9e9e")):
            if st["axis"] == "x":
                ax.add_patch(Rectangle((xmin, st["coord"] - w), width, 2 * w, color=colour, zorder=1, lw=0))
            else:
                ax.add_patch(Rectangle((st["coord"] - w, ymin), 2 * w, height, color=colour, zorder=1, lw=0))
    for x0, y0, x1, y1, _h in city.get("buildings", []):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="#c9b79c", zorder=2, lw=0))
    for k, s in enumerate(ds.sessions):
        ax.plot(
            s.poses[:, 0, 3],
            s.poses[:, 1, 3],
            "-",
            lw=1.2,
            color=SESSION_COLOURS[k % 7],
            zorder=3,
            label=f"{s.name} drive ({len(s)} scans, {s.season})",
        )
    poles: dict[int, GTPole] = {}
    for s in ds.sessions:
        for p in s.poles:
            poles.setdefault(p.id, p)
    for kind, (marker, colour) in POLE_STYLE.items():
        pts = [(p.x, p.y) for p in poles.values() if p.kind == kind]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.scatter(
                xs,
                ys,
                s=9 if kind != "bollard" else 4,
                marker=marker,
                c=colour,
                zorder=4,
                label=f"{kind} ({len(pts)})",
                linewidths=0,
            )
    for kind, (marker, colour) in CHANGE_STYLE.items():
        ch = [c for c in ds.changes if c.kind == kind]
        if ch:
            ax.scatter(
                [c.position[0] for c in ch],
                [c.position[1] for c in ch],
                s=70,
                marker=marker,
                c=colour,
                zorder=5,
                label=f"{kind.replace('_', ' ')} ({len(ch)})",
            )
            for c in ch:
                ax.annotate(
                    f"{c.id}/s{c.session}",
                    (c.position[0], c.position[1]),
                    fontsize=6,
                    zorder=6,
                    xytext=(3, 3),
                    textcoords="offset points",
                )
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"{ds.root.name}: {len(poles)} poles, {len(ds.changes)} changes, "
        f"{city.get('road_length_m', 0) / 1000:.1f} km of road"
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out
