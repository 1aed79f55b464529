"""The service's rooms: routers parse, authorise, call one service function and shape the answer; the
service functions own the transaction (no router commits)."""

from __future__ import annotations

import ast
from pathlib import Path

APP = Path(__file__).resolve().parents[2] / "app"


def test_no_router_commits_or_rolls_back() -> None:
    found = []
    for path in sorted(APP.glob("*/router.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Attribute) and node.attr in ("commit", "rollback"):
                found.append(f"{path.relative_to(APP.parent)}:{node.lineno} .{node.attr}()")
    assert found == []


def test_no_router_imports_another_router() -> None:
    found = []
    for path in sorted(APP.glob("*/*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").endswith(".router"):
                found.append(f"{path.relative_to(APP.parent)}: {node.module}")
    assert found == []


def test_no_router_queries_the_store() -> None:
    """Queries are the services': a router may name ``Session`` in a signature, nothing else of SQLAlchemy."""
    found = []
    for path in sorted(APP.glob("*/router.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("sqlalchemy"):
                names = [a.name for a in node.names]
                if (node.module, names) != ("sqlalchemy.orm", ["Session"]):
                    found.append(f"{path.relative_to(APP.parent)}:{node.lineno} {node.module} {names}")
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr in ("execute", "scalar", "scalars", "get", "query")
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "db"
            ):
                found.append(f"{path.relative_to(APP.parent)}:{node.lineno} db.{node.func.attr}()")
    assert found == []
