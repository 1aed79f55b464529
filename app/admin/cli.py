"""What ``poleimage keys`` does, against the database of the ``POLEIMAGE_*`` settings (migrated first). Only
``create`` makes a database where there is none: listing or revoking keys of a database that does not exist
is an error that says where it looked (run from another folder, the default SQLite file is another one)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import select
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from app.admin.keys import issue_key, withdraw_key
from app.core.db import make_engine, upgrade
from app.core.errors import ServiceError
from app.core.models import ApiKey
from app.core.settings import get_settings
from poleimage.errors import PoleImageError


class KeysError(PoleImageError):
    """A key command cannot be done: no such database, no such key."""


def database() -> str:
    """The database the key commands use, as a URL without its password."""
    return make_url(get_settings().resolved_database_url).render_as_string(hide_password=True)


@contextmanager
def _session(create: bool = False) -> Iterator[Session]:
    cfg = get_settings()
    if cfg.database_url is None:
        db_file = cfg.data_dir / "poleimage.db"
        if not create and not db_file.exists():
            raise KeysError(
                f"no database at {db_file.resolve()}: set POLEIMAGE_DATA_DIR to the service's data folder "
                "(or POLEIMAGE_DATABASE_URL), or create a key first"
            )
        cfg.data_dir.mkdir(parents=True, exist_ok=True)
    engine = make_engine(cfg.resolved_database_url, immediate=True)
    try:
        upgrade(engine)
        with sessionmaker(engine)() as db:
            yield db
    finally:
        engine.dispose()


def create(name: str, role: str) -> dict[str, Any]:
    with _session(create=True) as db:
        row, plain = issue_key(db, "cli", name, role)
        return {"id": row.id, "name": row.name, "role": row.role, "key": plain}


def revoke(key_id: int) -> dict[str, Any]:
    with _session() as db:
        try:
            row = withdraw_key(db, "cli", key_id)
        except ServiceError as e:  # no such key
            raise KeysError(e.detail) from e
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
