"""The scan pipeline in worker processes gives what it gives here, and outlives the death of a worker."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from poleimage.descriptor.encoder import Encoder
from poleimage.pipeline import PipelinePool, ScanPipeline
from poleimage.sim import Dataset


@pytest.fixture(scope="module")
def pool() -> Iterator[PipelinePool]:
    p = PipelinePool(Encoder.load(), processes=2)
    p.start()
    yield p
    p.close()


def test_pool_gives_the_same_poles_images_and_descriptors(pool: PipelinePool, small_dataset: Dataset) -> None:
    here = ScanPipeline(pool.encoder)
    for i in (0, 7, 30):
        pts = small_dataset.sessions[1].scan(i).points
        a, b = here.process(pts), pool.process(pts)
        assert a.poles == b.poles
        assert np.array_equal(a.images, b.images)
        np.testing.assert_array_equal(a.descriptors, b.descriptors)
        assert set(b.seconds) == {"ground", "detect", "image", "encode"}


def test_a_killed_worker_is_replaced_and_the_scan_runs(pool: PipelinePool, small_dataset: Dataset) -> None:
    pts = small_dataset.sessions[0].scan(3).points
    before = pool.process(pts)
    executor = pool._executor()
    for pid in list(executor._processes):
        os.kill(pid, signal.SIGKILL)
    after = pool.process(pts)
    assert after.poles == before.poles
    assert pool._executor() is not executor


def test_workers_leave_when_their_web_worker_is_killed(tmp_path: Path) -> None:
    script = tmp_path / "owner.py"
    script.write_text(
        "import sys, time\n"
        "from poleimage.descriptor.encoder import Encoder\n"
        "from poleimage.pipeline import PipelinePool\n"
        "if __name__ == '__main__':\n"
        "    p = PipelinePool(Encoder.load(), processes=2)\n"
        "    p.start()\n"
        "    print(*p._executor()._processes, flush=True)\n"
        "    time.sleep(120)\n"
    )
    owner = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    assert owner.stdout is not None
    pids = [int(p) for p in owner.stdout.readline().split()]
    assert len(pids) == 2
    owner.kill()  # SIGKILL: no shutdown code runs in the owner
    owner.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.2)
    assert not any(_alive(p) for p in pids)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie that nobody reaps is gone for our purpose
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False
