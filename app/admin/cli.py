"""What ``poleimage keys`` does, against the database of the ``POLEIMAGE_*`` settings (migrated first)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.admin.service import audit
from app.core.db import make_engine, upgrade
from app.core.models import ApiKey
from app.core.security import create_key, revoke_key
from app.core.settings import get_settings


@contextmanager
def _session() -> Iterator[Session]:
    cfg = get_settings()
    if cfg.database_url is None:
        cfg.data_dir.mkdir(parents=True, exist_ok=True)
    engine = make_engine(cfg.resolved_database_url, immediate=True)
    try:
        upgrade(engine)
        with sessionmaker(engine)() as db:
            yield db
    finally:
        engine.dispose()


def create(name: str, role: str) -> dict[str, Any]:
    with _session() as db:
        row, plain = create_key(db, name, role)
        audit(db, "cli", "key-create", f"key:{row.id}", name=row.name, role=row.role)
        db.commit()
        return {"id": row.id, "name": row.name, "role": row.role, "key": plain}


def revoke(key_id: int) -> dict[str, Any]:
    with _session() as db:
        row = revoke_key(db, key_id)
        audit(db, "cli", "key-revoke", f"key:{row.id}", name=row.name)
        db.commit()
        return {"id": row.id, "name": row.name, "revoked_at": str(row.revoked_at)}


def listing() -> list[dict[str, Any]]:
    with _session() as db:
        return [
            {
                "id": k.id,
                "name": k.name,
                "role": k.role,
                "prefix": k.prefix,
                "revoked": k.revoked_at is not None,
            }
            for k in db.scalars(select(ApiKey).order_by(ApiKey.id))
        ]
