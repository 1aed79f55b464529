"""The migrations make exactly the tables the models describe, and go down and up again."""

from __future__ import annotations

from pathlib import Path

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from app.core.db import Base, make_engine, upgrade


def test_the_migrations_make_the_models_tables(database_url: str) -> None:
    engine = make_engine(database_url)
    upgrade(engine)
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn, opts={"compare_type": False}), Base.metadata)
    assert diff == []
    engine.dispose()


def test_the_plan_view_migrates_down_and_up(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'm.db'}")
    upgrade(engine)
    assert "plan_tiles" in inspect(engine).get_table_names()
    from alembic import command
    from alembic.config import Config

    from app.core.db import migrations_dir

    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, "0007")
    assert "plan_tiles" not in inspect(engine).get_table_names()
    upgrade(engine)
    assert "plan_tiles" in inspect(engine).get_table_names()
    engine.dispose()
