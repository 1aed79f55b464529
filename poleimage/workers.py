"""How the scan pipeline's worker processes start: forked from a fork server that imported the pipeline
once (torch, Open3D, the models' code: seconds), so that each worker starts in a fraction of a second and
from a process with no threads of its own (a web worker has several). This module imports nothing heavy:
a service calls ``worker_context`` first thing, and the fork server imports the pipeline beside it."""

from __future__ import annotations

import math
import multiprocessing
import os
from multiprocessing import forkserver
from multiprocessing.context import BaseContext
from pathlib import Path

PRELOAD = ["poleimage.pipeline"]


def worker_context() -> BaseContext:
    """The multiprocessing context of the pipeline's workers, its fork server started (importing
    ``PRELOAD``) if it was not."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)  # no effect once the fork server runs
    forkserver.ensure_running()
    return ctx


def usable_cores() -> int:
    """The cores this process may use: its CPU affinity, capped by a container's CPU quota (cgroup v2)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            cores = min(cores, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return cores
