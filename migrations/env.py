"""Alembic environment: the database URL comes from the service settings (or a connection handed over by
``app.core.migrate``), the metadata from the service's models."""

from __future__ import annotations

from alembic import context

import app.core.models  # noqa: F401  (registers the tables on Base.metadata)
from app.core.db import Base, make_engine
from app.core.settings import get_settings

target_metadata = Base.metadata


def run_migrations() -> None:
    conn = context.config.attributes.get("connection")
    if conn is not None:
        context.configure(connection=conn, target_metadata=target_metadata, render_as_batch=True)
        with context.begin_transaction():
            context.run_migrations()
        return
    url = context.config.get_main_option("sqlalchemy.url") or get_settings().resolved_database_url
    if context.is_offline_mode():
        context.configure(url=url, target_metadata=target_metadata, literal_binds=True)
        with context.begin_transaction():
            context.run_migrations()
        return
    engine = make_engine(url)
    with engine.connect() as connection:
        context.configure(connection=connection, target_metadata=target_metadata, render_as_batch=True)
        with context.begin_transaction():
            context.run_migrations()
    engine.dispose()


run_migrations()
