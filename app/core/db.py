"""Database engine, sessions, migrations and the declarative base that alembic's env.py reads."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.orm import DeclarativeBase, sessionmaker

logger = logging.getLogger(__name__)


class Base(DeclarativeBase):
    """Base of every table; ``Base.metadata`` is what the migrations describe."""


def make_engine(url: str, immediate: bool = False) -> Engine:
    """An engine for ``url``; SQLite files get WAL journaling, enforced foreign keys and a busy timeout, and
    with ``immediate`` every transaction starts with BEGIN IMMEDIATE (takes the write lock at once)."""
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30.0})

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
            dbapi_conn.isolation_level = None  # SQLAlchemy's "begin" event below emits BEGIN itself
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA synchronous=FULL")  # an acknowledged scan survives a power cut
            cur.execute("PRAGMA journal_size_limit=67108864")  # the WAL shrinks back after checkpoints
            cur.close()

        @event.listens_for(engine, "begin")
        def _begin(conn: Any) -> None:
            conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=10)


def make_sessionmaker(engine: Engine) -> sessionmaker[Any]:
    return sessionmaker(engine, expire_on_commit=False)


def database_trouble(engine: Engine) -> str | None:
    """None when the database answers a query; else the driver error's name (what a readiness probe says)."""
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:  # any driver error means not ready
        return type(exc).__name__
    return None


def migrations_dir() -> Path:
    """The alembic scripts: beside the package in a checkout, or in the working directory (the image)."""
    here = Path(__file__).resolve().parents[2] / "migrations"
    for cand in (here, Path.cwd() / "migrations"):
        if (cand / "env.py").exists():
            return cand
    raise FileNotFoundError("the migrations folder (migrations/env.py) is neither beside app/ nor in the cwd")


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Run the migrations on ``engine`` up to ``revision``."""
    from alembic import command
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)
    logger.info("database migrated to %s", revision)
