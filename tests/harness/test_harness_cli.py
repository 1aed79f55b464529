"""The ``poleimage`` command is the science's commands, the service's and the harness's, and building it
changes nothing of the science's own command (``poleimage.cli``), which never imports the harness."""

from __future__ import annotations

import ast
from pathlib import Path

import typer
from typer.testing import CliRunner

import app.cli as service
import poleimage.cli as science
from harness.cli import app

HARNESS = {"eval": {"service", "crash"}, "bench": {"service"}}
FORBIDDEN = {"app", "harness", "fastapi", "starlette", "sqlalchemy", "alembic"}


def _commands(t: typer.Typer) -> dict[str, set[str]]:
    root = typer.main.get_command(t)
    return {
        name: set(getattr(cmd, "commands", {}))
        for name, cmd in root.commands.items()  # type: ignore[attr-defined]
    }


def test_the_command_has_the_science_s_commands_the_service_s_and_the_harness_s() -> None:
    whole, own, theirs = _commands(app), _commands(science.app), _commands(service.app)
    assert set(whole) == set(own) | set(theirs) and not set(own) & set(theirs)
    assert {"serve", "keys", "settings"} <= set(theirs)
    for group, names in whole.items():
        assert names == (own | theirs)[group] | HARNESS.get(group, set()), group
    assert not (own["eval"] & HARNESS["eval"]) and not (own["bench"] & HARNESS["bench"])
    res = CliRunner().invoke(app, ["bench", "service", "--help"])
    assert res.exit_code == 0 and "Robots uploading at once" in res.output


def test_no_module_of_the_science_imports_the_service_or_the_harness() -> None:
    # every import statement, at the top of a module or inside a function
    root = Path(science.__file__).resolve().parents[1]
    found = []
    for path in sorted((root / "poleimage").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom) and node.level == 0
                else []
            )
            found += [f"{path.relative_to(root)}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    assert found == []
