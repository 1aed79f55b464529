"""The science's commands of ``poleimage``, one module per group: ``sim`` (``sim``, ``preview``), ``detect``,
``data`` (``collect``, ``show-images``), ``changes``, ``train``, ``evaluate``, ``evaluate_change`` and
``evaluate_sensors`` (``eval ...``), ``bench``, ``robot`` (``upload``, ``calibrate``); ``common`` what
they share, ``groups`` the Typer apps. Each command turns library errors into a message and an exit code.
``harness/cli.py`` adds the service's commands and those that drive a running service."""

from __future__ import annotations

from poleimage.cli import (
    bench,
    changes,
    data,
    detect,
    evaluate,
    evaluate_change,
    evaluate_sensors,
    robot,
    sim,
    train,
)
from poleimage.cli.groups import app, bench_app, eval_app, train_app

__all__ = [
    "app",
    "bench",
    "bench_app",
    "changes",
    "data",
    "detect",
    "eval_app",
    "evaluate",
    "evaluate_change",
    "evaluate_sensors",
    "robot",
    "sim",
    "train",
    "train_app",
]
