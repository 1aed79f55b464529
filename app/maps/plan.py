"""The map's plan view: every posed scan's static returns counted into tiles (``poleimage.plan``), a row
per tile and map version, read back as of a version and drawn as PNG. Helpers flush; the caller commits."""

from __future__ import annotations

import logging
import zlib
from collections.abc import Sequence
from datetime import datetime
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.core.errors import NotFoundError
from app.core.models import PlanTile
from app.core.render import png
from app.maps.service import latest_version
from poleimage.plan import (
    LEVELS,
    PlanError,
    accumulate,
    empty_tile,
    pack_tile,
    render,
    tile_bounds,
    tile_m,
    unpack_tile,
)

logger = logging.getLogger(__name__)


def _upto(db: Session, version: int | None) -> int:
    """The newest row version a reading as of map ``version`` takes: that version, or (None: now) the rows
    of the version to come, which count the scans since the latest."""
    return latest_version(db) + 1 if version is None else version


def _span(box: tuple[float, float, float, float], level: int) -> tuple[int, int, int, int]:
    """(tx0, ty0, tx1, ty1): the tiles of ``level`` that the box (x0, y0, x1, y1, metres) meets."""
    s = tile_m(level)
    return (
        int(np.floor(box[0] / s)),
        int(np.floor(box[1] / s)),
        int(np.floor(box[2] / s)),
        int(np.floor(box[3] / s)),
    )


def _newest(
    db: Session, level: int, span: tuple[int, int, int, int], upto: int
) -> dict[tuple[int, int], PlanTile]:
    """The newest row with version <= ``upto`` of each tile of ``level`` within ``span`` (tx0, ty0, tx1, ty1),
    by (tx, ty), in the order of their rows."""
    tx0, ty0, tx1, ty1 = span
    newest = (
        select(PlanTile.tx, PlanTile.ty, func.max(PlanTile.version).label("v"))
        .where(
            PlanTile.level == level,
            PlanTile.version <= upto,
            PlanTile.tx.between(tx0, tx1),
            PlanTile.ty.between(ty0, ty1),
        )
        .group_by(PlanTile.tx, PlanTile.ty)
        .subquery()
    )
    rows = db.scalars(
        select(PlanTile)
        .join(
            newest,
            (PlanTile.tx == newest.c.tx) & (PlanTile.ty == newest.c.ty) & (PlanTile.version == newest.c.v),
        )
        .where(PlanTile.level == level)
        .order_by(PlanTile.ty, PlanTile.tx)
    )
    return {(r.tx, r.ty): r for r in rows}


def _readable(row: PlanTile) -> npt.NDArray[np.uint8]:
    """A stored tile's counts; a tile that cannot be read is started again (logged): the plan view is drawn
    from the scans, and a scan is never refused for it."""
    try:
        return unpack_tile(row.counts)
    except (PlanError, zlib.error) as e:
        logger.error(
            "plan tile %d,%d of level %d (version %d) unreadable, started again: %s",
            row.tx,
            row.ty,
            row.level,
            row.version,
            e,
        )
        return empty_tile()


def add_scan(
    db: Session, world_xy: npt.NDArray[np.float64], kind: npt.NDArray[np.uint8], now: datetime
) -> int:
    """Count one posed scan's plan cells (``PlanPoints.to_world`` and its kinds) into the tiles of every
    level, in the rows of the map version to come (copied from the newest earlier row the first time). The
    caller holds the map lock (``lock_map``): tiles are read, added to and written back. Returns the rows
    written."""
    draft = _upto(db, None)
    if not len(world_xy):
        return 0
    box = (*world_xy.min(axis=0), *world_xy.max(axis=0))
    written = 0
    for level in range(LEVELS):
        rows = _newest(db, level, _span(box, level), draft)
        counts = {k: _readable(r) for k, r in rows.items()}
        for key in accumulate(counts, world_xy, kind, level):
            row = rows.get(key)
            if row is None or row.version != draft:
                row = PlanTile(
                    level=level,
                    tx=key[0],
                    ty=key[1],
                    version=draft,
                    scans=0 if row is None else row.scans,
                    counts=b"",
                )
                db.add(row)
            row.counts = pack_tile(counts[key])
            row.scans += 1
            row.updated_at = now
            written += 1
    db.flush()
    return written


def plan_level(box: tuple[float, float, float, float], max_tiles: int = 64) -> int:
    """The finest level at which the box (x0, y0, x1, y1, metres) takes at most ``max_tiles`` tiles."""
    for level in range(LEVELS):
        tx0, ty0, tx1, ty1 = _span(box, level)
        if (tx1 - tx0 + 1) * (ty1 - ty0 + 1) <= max_tiles:
            return level
    return LEVELS - 1


def tiles_in(
    db: Session, level: int, box: tuple[float, float, float, float], version: int | None = None
) -> Sequence[PlanTile]:
    """The tiles of ``level`` that meet the box (x0, y0, x1, y1, metres), as of map ``version`` (None: now,
    with the scans since the latest version), newest row of each."""
    return list(_newest(db, level, _span(box, level), _upto(db, version)).values())


def tile_png(db: Session, level: int, tx: int, ty: int, version: int | None = None) -> bytes:
    """Tile (tx, ty) of ``level`` as a PNG (``poleimage.plan.render``), as of map ``version`` (None: now)."""
    upto = _upto(db, version)
    row = _newest(db, level, (tx, ty, tx, ty), upto).get((tx, ty))
    if row is None:
        raise NotFoundError(f"no scan has drawn plan tile {tx},{ty} of level {level} (as of version {upto})")
    return png(render(_readable(row)), scale=1)


def plan_tile(t: PlanTile, prefix: str = "/v1/map/plan") -> dict[str, Any]:
    """A tile as ``/v1/map/plan`` lists it: its index, bounds (metres), rows' version, scans and its PNG."""
    return {
        "tx": t.tx,
        "ty": t.ty,
        "bounds": tile_bounds(t.level, t.tx, t.ty),
        "version": t.version,
        "scans": t.scans,
        "updated_at": t.updated_at,
        "href": f"{prefix}/{t.level}/{t.tx}/{t.ty}.png",
    }
