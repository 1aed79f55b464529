"""PNG pictures for people: Pole-Images, difference images, drift plots."""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from PIL import Image

from poleimage.change.evidence import CylinderGrid, Votes, cell_states, compare
from poleimage.change.scorer import VolumeScorer
from poleimage.descriptor.image import PoleImageConfig
from poleimage.segmentation.classes import FOLIAGE, PERSON, VEHICLE

SCALE = 2


def png(rgb_or_gray: npt.NDArray[np.uint8], scale: int = SCALE) -> bytes:
    img = Image.fromarray(rgb_or_gray)
    if scale != 1:
        img = img.resize((img.width * scale, img.height * scale), Image.Resampling.NEAREST)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def pole_image_png(image: npt.NDArray[np.uint8], config: PoleImageConfig | None = None) -> bytes:
    """A Pole-Image as black returns on white, the highest band on top, with its axes: the bearing about
    the pole along the bottom (degrees counter-clockwise from the frame's +x: the map's for observations
    with a pose) and the height above the pole's base up the left (metres)."""
    return with_image_axes(np.where(image[::-1] > 0, 0, 255).astype(np.uint8), config)


def with_image_axes(picture: npt.NDArray[np.uint8], config: PoleImageConfig | None = None) -> bytes:
    """A picture of a Pole-Image's cells ((rows, cols) grey or (rows, cols, 3) colour, the highest band in
    row 0) as a PNG with the Pole-Image's axes: bearing along the bottom, height up the left."""
    from PIL import ImageDraw

    cfg = config or PoleImageConfig()
    rows, cols = picture.shape[:2]
    body = Image.fromarray(picture).resize((cols * SCALE, rows * SCALE), Image.Resampling.NEAREST)
    left, bottom = 34, 30
    out = Image.new(body.mode, (body.width + left + 8, body.height + bottom + 4), "white")
    out.paste(body, (left, 4))
    draw = ImageDraw.Draw(out)
    ink, rule, label = ("black", "grey", "dimgrey")
    draw.rectangle((left - 1, 3, left + body.width, 4 + body.height), outline=rule)
    for deg in range(0, 361, 45):
        x = left + round(deg / 360 * body.width)
        draw.line((x, 4 + body.height, x, 8 + body.height), fill=ink)
        draw.text((x - 8, 9 + body.height), f"{deg}", fill=ink)
    draw.text((left + body.width // 2 - 40, 19 + body.height), "bearing, degrees", fill=label)
    span = cfg.max_height_m - cfg.min_height_m
    for h in (0.5, 1.0, 2.0, 3.0, 4.0):
        if cfg.min_height_m <= h <= cfg.max_height_m:
            y = 4 + round((cfg.max_height_m - h) / span * body.height)
            draw.line((left - 5, y, left - 1, y), fill=ink)
            draw.text((2, y - 5), f"{h:g} m", fill=ink)
    buf = io.BytesIO()
    out.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def drift_png(
    drifts: Sequence[float], thresholds: Sequence[float | None], labels: Sequence[str], title: str
) -> bytes:
    """Drift of each observation against its threshold, oldest first."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 2.6), dpi=100)
    ax = fig.subplots()
    x = np.arange(len(drifts))
    th = np.array([np.nan if t is None else t for t in thresholds], dtype=np.float64)
    d = np.asarray(drifts, dtype=np.float64)
    over = d > np.nan_to_num(th, nan=np.inf)
    ax.plot(x, d, "-", color="#555", lw=1)
    ax.scatter(x[~over], d[~over], s=18, color="#2a7", label="within threshold", zorder=3)
    ax.scatter(x[over], d[over], s=22, color="#d33", label="beyond threshold", zorder=3)
    if np.isfinite(th).any():
        ax.step(x, th, where="mid", color="#d33", ls="--", lw=1, label="threshold")
    ax.set_xticks(x, labels, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("drift (L2)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


# colours of the segmenter's classes in the top view; static returns by height
CLASS_RGB = {VEHICLE: (230, 60, 40), PERSON: (240, 160, 0), FOLIAGE: (60, 170, 60)}


def top_view_png(
    points: npt.NDArray[np.float32],
    radius_m: float = 3.0,
    size: int = 240,
    labels: npt.NDArray[np.uint8] | None = None,
) -> bytes:
    """The local points seen from above (x right, y up), the pole at the centre: static returns coloured by
    height (blue low, red high), vehicles red, people orange and foliage green where ``labels`` says."""
    img = np.full((size, size, 3), 255, np.uint8)
    c = size / 2
    r = np.linspace(0, 2 * np.pi, 180)
    ring = (c + (c - 2) * np.cos(r)).astype(int), (c - (c - 2) * np.sin(r)).astype(int)
    img[np.clip(ring[1], 0, size - 1), np.clip(ring[0], 0, size - 1)] = (200, 200, 200)
    if len(points):
        px = np.clip((c + points[:, 0] / radius_m * (c - 2)).astype(int), 0, size - 1)
        py = np.clip((c - points[:, 1] / radius_m * (c - 2)).astype(int), 0, size - 1)
        t = np.clip(points[:, 2] / 4.2, 0.0, 1.0)
        rgb = np.stack([255 * t, 80 + 100 * (1 - t), 255 * (1 - t)], axis=1).astype(np.uint8)
        if labels is not None and len(labels) == len(points):
            for k, colour in CLASS_RGB.items():
                rgb[labels == k] = colour
        img[py, px] = rgb
    img[int(c) - 2 : int(c) + 3, int(c) - 2 : int(c) + 3] = (0, 0, 0)
    # a scale: one metre, bottom left
    metre = round((c - 2) / radius_m)
    img[size - 8 : size - 6, 6 : 6 + metre] = (0, 0, 0)
    img[size - 11 : size - 3, 6] = img[size - 11 : size - 3, 6 + metre - 1] = (0, 0, 0)
    from PIL import ImageDraw

    pic = Image.fromarray(img)
    ImageDraw.Draw(pic).text((10 + metre, size - 16), "1 m", fill=(0, 0, 0))
    buf = io.BytesIO()
    pic.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def side_view_png(
    points: npt.NDArray[np.float32],
    labels: npt.NDArray[np.uint8] | None,
    shaft: tuple[float, float, tuple[float, float] | None],
    title: str,
    axes: tuple[str, str] = ("x", "y"),
    slab_m: float = 0.75,
    radius_m: float = 3.0,
) -> bytes:
    """Is it upright? A pole seen from the side twice, across the first axis and across the second: its
    local points (M, 3) metres about its base (those within ``slab_m`` of the axis along the other axis;
    static returns dark, vehicles, people and foliage in their colours), the vertical through the base
    dashed, and the shaft as detected, ``shaft`` = (radius, height, lean), in blue along its fitted lean
    (dx/dz, dy/dz in the same axes), or in grey upright where its lean was not measured."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon

    radius, height, lean = shaft
    fig = Figure(figsize=(6.4, 3.8), dpi=100)
    panels = fig.subplots(1, 2, sharey=True)
    colour = np.tile(np.array([[60, 60, 70]], np.float64), (len(points), 1))
    if labels is not None and len(labels) == len(points):
        for k, rgb in CLASS_RGB.items():
            colour[labels == k] = rgb
    top = max(4.5, height + 0.3)
    for i, ax in enumerate(panels):
        across, along = points[:, i], points[:, 1 - i]
        near = np.abs(along) <= slab_m
        ax.scatter(across[near], points[near, 2], s=2, c=colour[near] / 255.0, linewidths=0)
        ax.axvline(0.0, color="#999", ls="--", lw=1)
        ax.axhline(0.0, color="#bbb", lw=1)
        slope = 0.0 if lean is None else float(lean[i])
        ax.add_patch(
            Polygon(
                [
                    (-radius, 0.0),
                    (radius, 0.0),
                    (radius + slope * height, height),
                    (-radius + slope * height, height),
                ],
                closed=True,
                color="#9aa" if lean is None else "#1f6fd1",
                zorder=3,
                label="the shaft, lean not measured" if lean is None else "the shaft as fitted",
            )
        )
        ax.set_xlim(-radius_m, radius_m)
        ax.set_ylim(-0.5, top)
        ax.set_aspect("equal")
        ax.set_xlabel(f"{axes[i]} (m)")
        ax.tick_params(labelsize=7)
    panels[1].legend(fontsize=7, loc="upper right")
    panels[0].set_ylabel("height above the base (m)")
    fig.suptitle(f"{title}\nreturns within {slab_m:g} m of the axis across each view", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def evidence_png(
    grid: CylinderGrid,
    reference: Votes,
    current: Votes,
    title: str,
    proposed: Sequence[int] = (),
    nearest_m: float = 0.0,
) -> bytes:
    """A pass against its pole's reference, from above and from the side (metres about the pole): static
    structure of the reference (grey) and of the pass (blue), added cells (green), removed (red), the
    proposed region outlined, and the space neither saw shaded."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Patch

    ref, cur = cell_states(reference, grid), cell_states(current, grid)
    ev = compare(grid, reference, current, nearest_m, VolumeScorer())  # its regions, not their scores
    # per cell, in the order in which they show along a line of sight (the highest wins): 0 outside the
    # cylinder, 1 not seen by both, 2 seen empty by both, 3 the reference's, 4 the pass's, 5 both's,
    # 6 removed, 7 added
    kind = np.zeros(grid.shape, np.uint8)
    kind[grid.inside] = 1
    kind[ref.seen & cur.seen] = 2
    kind[ref.occupied] = 3
    kind[cur.occupied] = 4
    kind[ref.occupied & cur.occupied] = 5
    changed = np.zeros(kind.size, bool)
    for r in ev.regions:
        changed[list(r.flat_cells)] = True
    changed = changed.reshape(grid.shape)
    kind[changed & ref.occupied & ~cur.occupied] = 6
    kind[changed & cur.occupied] = 7
    outline = np.zeros(kind.size, bool)
    outline[list(proposed)] = True
    outline = outline.reshape(grid.shape)
    colours = np.array(
        [
            [255, 255, 255],
            [218, 218, 228],
            [252, 252, 252],
            [150, 150, 150],
            [70, 120, 200],
            [60, 60, 60],
            [215, 50, 50],
            [30, 170, 70],
        ],
        np.uint8,
    )

    def view(axis: int) -> npt.NDArray[np.uint8]:
        out: npt.NDArray[np.uint8] = colours[kind.max(axis=axis)]
        return out

    v, lo, hi = grid.config.voxel_m, grid.lower - grid.base, grid.upper - grid.base
    fig = Figure(figsize=(7.6, 3.6), dpi=100)
    top_ax, side_ax = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.0]})
    top_ax.imshow(view(2).transpose(1, 0, 2), origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]))
    top_ax.contour(
        outline.any(axis=2).T.astype(float),
        levels=[0.5],
        colors="k",
        linewidths=1.0,
        extent=(lo[0] + v / 2, hi[0] - v / 2, lo[1] + v / 2, hi[1] - v / 2),
    )
    top_ax.plot(0, 0, "k+", ms=8)
    top_ax.add_patch(Circle((0.0, 0.0), grid.config.radius_m, fill=False, ls="--", lw=0.6, color="#888"))
    top_ax.set_xlabel("east of the pole (m)")
    top_ax.set_ylabel("north of the pole (m)")
    top_ax.set_title("from above", fontsize=9)
    side_ax.imshow(view(1).transpose(1, 0, 2), origin="lower", extent=(lo[0], hi[0], lo[2], hi[2]))
    side_ax.axvline(0, color="k", lw=0.8, ls=":")
    side_ax.set_xlabel("east of the pole (m)")
    side_ax.set_ylabel("above its base (m)")
    side_ax.set_title("from the south", fontsize=9)
    side_ax.set_aspect("equal")
    handles = [
        Patch(color=colours[k] / 255, label=name)
        for k, name in (
            (3, "reference"),
            (4, "this pass"),
            (5, "both"),
            (7, "added"),
            (6, "removed"),
            (1, "not seen by both"),
        )
    ]
    fig.legend(handles=handles, loc="lower center", ncol=6, fontsize=7, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def tilt_png(
    scan_leans: Sequence[tuple[float, float]],
    reference_lean: tuple[float, float],
    pass_lean: tuple[float, float],
    azimuth_deg: float,
    title: str,
    height_m: float = 4.0,
) -> bytes:
    """A pole's shaft seen from two sides, across the way it tilted and along it (metres about its base):
    the axis each scan of the pass read (thin), the pass's (blue) and the map's (grey, dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    a = np.radians(azimuth_deg)
    along, across = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    z = np.linspace(0.0, height_m, 2)
    fig = Figure(figsize=(6.4, 4.0), dpi=100)
    for ax, axis, name in zip(
        fig.subplots(1, 2, sharey=True),
        (along, across),
        ("from the side: the tilt left to right", "facing the tilt"),
        strict=True,
    ):
        for k, lean in enumerate(scan_leans):
            label = "each scan of the pass" if k == 0 else None
            ax.plot(z * float(np.dot(lean, axis)), z, color="#9ec5fe", lw=0.8, label=label)
        for lean, style, colour, label in (
            (reference_lean, "--", "#888", "axis in the map"),
            (pass_lean, "-", "#1f6feb", "axis of the pass (median)"),
        ):
            ax.plot(z * float(np.dot(lean, axis)), z, ls=style, color=colour, lw=1.8, label=label)
        ax.set_xlim(-1.0, 1.0)
        ax.set_ylim(0.0, height_m + 0.5)
        ax.set_aspect("equal")
        ax.set_xlabel("metres from the base")
        ax.set_title(name, fontsize=9)
    fig.axes[0].set_ylabel("above the base (m)")
    fig.axes[0].legend(loc="upper left", fontsize=7, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
