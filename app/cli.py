"""The service's own commands, part of ``poleimage`` (``harness/cli.py`` puts them beside the science's):
``serve``, ``keys`` (API keys, on the database of the ``POLEIMAGE_*`` settings) and ``settings``."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated

import typer
from rich.table import Table

from app.admin import cli as keys
from poleimage.cli.common import console, errors, fail, out

app = typer.Typer(help="The map-maintenance service.", no_args_is_help=True)
keys_app = typer.Typer(
    help="API keys of the service (database from POLEIMAGE_* settings).", no_args_is_help=True
)
app.add_typer(keys_app, name="keys")


@app.command()
def serve(
    host: Annotated[str, typer.Option(help="interface to listen on")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port")] = 8000,
    workers: Annotated[int, typer.Option(help="worker processes")] = 1,
) -> None:
    """Run the map-maintenance web service (settings from POLEIMAGE_* environment variables)."""
    import os

    from app.core.settings import get_settings
    from poleimage.workers import usable_cores, worker_context

    if workers == 1 and get_settings().resolved_pipeline_processes:
        worker_context()  # the pipeline workers' fork server imports torch while this process does
    import uvicorn

    from app.main import create_app

    if workers > 1 and "POLEIMAGE_PIPELINE_PROCESSES" not in os.environ:
        # each web worker runs its own pipeline processes: share the cores out rather than multiply them
        os.environ["POLEIMAGE_PIPELINE_PROCESSES"] = str(max(1, usable_cores() // workers))
    # uvicorn's workers import the factory by its path in each process
    factory = f"{create_app.__module__}:{create_app.__name__}"
    uvicorn.run(factory, factory=True, host=host, port=port, workers=workers)


@app.command("settings")
def settings_cmd() -> None:
    """Every setting of the service (POLEIMAGE_* environment variables) with its default, as a Markdown
    table (README.md holds the same)."""
    from app.core.settings import settings_table

    out.print(settings_table(), highlight=False, soft_wrap=True)


def _say_database() -> None:
    """Which database a key command uses (a command run from another folder uses another SQLite file)."""
    console.print(f"database: {keys.database()}", highlight=False, soft_wrap=True)


class RoleChoice(StrEnum):
    robot = "robot"
    operator = "operator"
    admin = "admin"


@keys_app.command("create")
def keys_create(
    name: Annotated[
        list[str], typer.Option(help="who holds it: a robot's or a person's name (repeat with --role)")
    ],
    role: Annotated[
        list[RoleChoice],
        typer.Option(help="robot: upload and read; operator: decide; admin: all (one per --name)"),
    ],
) -> None:
    """Create an API key; it is printed once and stored only as a hash. Several keys at once: repeat
    --name and --role in pairs (--name a --role robot --name b --role admin); each key is printed on a
    line of its own, in the order given."""
    if len(name) != len(role):
        fail(f"{len(name)} --name and {len(role)} --role: give one --role for each --name")
    _say_database()
    for who, what in zip(name, role, strict=True):
        with errors():
            made = keys.create(who, what.value)
        console.print(
            f"key {made['id']} ({made['role']}, {made['name']}); store it now, it is not shown again:"
        )
        out.print(made["key"], highlight=False)


@keys_app.command("revoke")
def keys_revoke(key_id: Annotated[int, typer.Argument(help="the key's id (poleimage keys list)")]) -> None:
    """Revoke a key: it stops working at once."""
    _say_database()
    with errors():
        done = keys.revoke(key_id)
    out.print(f"revoked key {done['id']} ({done['name']})")


@keys_app.command("list")
def keys_list() -> None:
    """Every key: id, name, role, whether revoked (never the keys themselves)."""
    _say_database()
    table = Table("id", "name", "role", "prefix", "revoked")
    with errors():
        listed = keys.listing()
    for k in listed:
        table.add_row(str(k["id"]), k["name"], k["role"], k["prefix"], "yes" if k["revoked"] else "")
    out.print(table)


if __name__ == "__main__":  # pragma: no cover
    app()
