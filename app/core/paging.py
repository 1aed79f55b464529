"""One page of a query and the count of all its rows: the list endpoints' ``{"data": [...], "count": N}``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Any, TypeVar

from fastapi import Query
from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from app.core.deps import MAX_ID

T = TypeVar("T")
LimitQuery = Annotated[int, Query(ge=1, le=1000, description="rows in this page")]
OffsetQuery = Annotated[int, Query(ge=0, le=MAX_ID, description="rows skipped before it")]


def page(db: Session, q: Select[T], order: Any, limit: int, offset: int) -> tuple[Sequence[T], int]:
    count = db.scalar(select(func.count()).select_from(q.subquery())) or 0
    return db.scalars(q.order_by(order).limit(limit).offset(offset)).all(), int(count)
