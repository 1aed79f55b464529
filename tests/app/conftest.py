"""The service under test: the real app, real migrations, a real database — an SQLite file per test, and
PostgreSQL (127.0.0.1:5432, trust auth) in a database of this test run's own, emptied after each test."""

from __future__ import annotations

import copy
import hashlib
import json
import os
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from app.core.db import Base
from app.core.security import create_key
from app.core.settings import Settings
from app.main import create_app
from poleimage.detection.window import Window
from poleimage.pipeline import ScanPipeline, ScanPoles
from poleimage.sensors import SensorReading

PG_ADMIN_URL = os.environ.get("POLEIMAGE_TEST_PG", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
# every table of the models: each PostgreSQL test starts from empty ones (a hand-kept list missed a new table)
TABLES = tuple(Base.metadata.tables)


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    """A database of this test run's own on the local PostgreSQL server; skipped when there is none."""
    admin = create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT")
    name = f"poleimage_test_{uuid.uuid4().hex[:8]}"
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
    except Exception as e:  # no server here: the PostgreSQL half of the tests cannot run
        admin.dispose()
        pytest.skip(f"PostgreSQL not reachable at {PG_ADMIN_URL} ({type(e).__name__})")
    url = PG_ADMIN_URL.rsplit("/", 1)[0] + f"/{name}"
    yield url
    with admin.connect() as conn:
        conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    admin.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'service.db'}"
        return
    url: str = request.getfixturevalue("pg_url")
    yield url
    eng = create_engine(url)
    with eng.begin() as conn:
        present = set(
            conn.execute(text("SELECT tablename FROM pg_tables WHERE schemaname = 'public'")).scalars()
        )
        tables = [t for t in TABLES if t in present]
        if tables:
            conn.execute(text(f"TRUNCATE {', '.join(tables)} RESTART IDENTITY CASCADE"))
    eng.dispose()


@dataclass
class Service:
    """A running app with one key of each role."""

    client: TestClient
    robot: str
    operator: str
    admin: str

    def auth(self, key: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {key}"}

    def upload(
        self,
        content: bytes,
        metadata: dict[str, Any] | str,
        filename: str = "000000.bin",
        key: str | None = None,
        idempotency_key: str | None = None,
    ) -> httpx.Response:
        headers = self.auth(key or self.robot)
        if idempotency_key:
            headers["Idempotency-Key"] = idempotency_key
        meta = metadata if isinstance(metadata, str) else json.dumps(metadata)
        res: httpx.Response = self.client.post(
            "/v1/scans", files={"file": (filename, content)}, data={"metadata": meta}, headers=headers
        )
        return res

    def get(self, path: str, key: str | None = None, **params: Any) -> httpx.Response:
        res: httpx.Response = self.client.get(path, params=params, headers=self.auth(key or self.robot))
        return res

    def post(self, path: str, body: dict[str, Any], key: str | None = None) -> httpx.Response:
        res: httpx.Response = self.client.post(path, json=body, headers=self.auth(key or self.operator))
        return res

    def count(self, path: str) -> int:
        return int(self.get(path, key=self.admin).json()["count"])


# What the in-process services' pipelines made of each scan, for the whole test run: the service tests send
# the small town's scans again and again, and the pipeline is a function of the scan, its sensor, the
# encoder, the segmenter and the config (tests/test_pipeline.py holds it to that: the pool's answers equal
# the in-process ones). A test that swaps the segmenter for its own gets its own runs.
_PIPELINE_RUNS: dict[tuple[str, str, str, str | None, bytes], ScanPoles] = {}


class _RememberingPipeline(ScanPipeline):
    """A ScanPipeline that runs each scan once per test run and answers a copy of that run afterwards."""

    def __init__(self, inner: ScanPipeline) -> None:
        self.__dict__.update(inner.__dict__)

    def process(
        self,
        points: Any,
        sensor: str | None = None,
        window: Window | None = None,
        reading: SensorReading | None = None,
    ) -> ScanPoles:
        if window is not None:  # a window's answer depends on the scans before: run it each time
            return super().process(points, sensor, window, reading)
        digest = hashlib.blake2b(points.tobytes(), digest_size=16).digest()
        # a reading handed on changes nothing of the answer (tests/test_pipeline.py), only its cost
        key = (self.encoder.version, self.segmenter.version, self.config.model_dump_json(), sensor, digest)
        if key not in _PIPELINE_RUNS:
            _PIPELINE_RUNS[key] = super().process(points, sensor, reading=reading)
        return copy.deepcopy(_PIPELINE_RUNS[key])


def make_service(database_url: str, tmp_path: Path, **settings: Any) -> Iterator[Service]:
    # the pipeline in the test's own process (its worker processes are tested on a real server)
    settings.setdefault("pipeline_processes", 0)
    app = create_app(Settings(data_dir=tmp_path, database_url=database_url, **settings))
    with TestClient(app) as client:
        state = app.state.service
        assert isinstance(state.pipeline, ScanPipeline)
        state.pipeline = _RememberingPipeline(state.pipeline)
        with app.state.service.writes() as db:
            keys = [create_key(db, role, role)[1] for role in ("robot", "operator", "admin")]
            db.commit()
        yield Service(client, *keys)


@pytest.fixture
def service(database_url: str, tmp_path: Path) -> Iterator[Service]:
    yield from make_service(database_url, tmp_path)
