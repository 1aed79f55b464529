"""An observation's pictures, for the API and the console alike: its Pole-Image, its local points from above
and from the side."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.core.blobs import unpack_image, unpack_labels, unpack_points
from app.core.errors import NotFoundError
from app.core.models import Observation, Scan
from app.core.render import pole_image_png, side_view_png, top_view_png
from poleimage.change.lean import lean_deg
from poleimage.matching import yaw_of

ObservationPicture = Literal["image", "points", "side"]


def get_observation(db: Session, observation_id: int) -> tuple[Observation, Scan]:
    """The observation and its scan; NotFoundError when there is none."""
    row = db.execute(
        select(Observation, Scan)
        .join(Scan, Scan.id == Observation.scan_id)
        .where(Observation.id == observation_id)
    ).first()
    if row is None:
        raise NotFoundError(f"observation {observation_id} does not exist")
    return row[0], row[1]


def observation_png(db: Session, observation_id: int, picture: ObservationPicture) -> bytes:
    """The observation's Pole-Image, or its local points from above or from the side (with the shaft's lean),
    map axes where its scan has a pose, else the sensor's."""
    o, scan = get_observation(db, observation_id)
    if picture == "image":
        return pole_image_png(unpack_image(o.image))
    pts = unpack_points(o.local_points)
    labels = unpack_labels(o.local_labels, len(pts))
    if scan.pose is None:
        axes, lean = ("sensor x", "sensor y"), None
    else:  # the stored points have sensor axes; the lean and the reader have the map's
        yaw = yaw_of(np.asarray(scan.pose, np.float64).reshape(4, 4))
        c, s = math.cos(yaw), math.sin(yaw)
        pts = np.column_stack([c * pts[:, 0] - s * pts[:, 1], s * pts[:, 0] + c * pts[:, 1], pts[:, 2]])
        axes, lean = ("map x", "map y"), o.lean
    if picture == "points":
        return top_view_png(pts.astype(np.float32), labels=labels)
    upright = (
        "shaft not seen well enough to fit"
        if lean is None
        else f"shaft {lean_deg(lean):.1f}° from the vertical"
    )
    title = f"observation {o.id} (scan {scan.id}), {o.range_m:.1f} m from the sensor: {upright}"
    return side_view_png(pts.astype(np.float32), labels, (o.radius, o.height, lean), title, axes)
