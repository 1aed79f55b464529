from pathlib import Path

from fastapi.testclient import TestClient

from app.core.settings import Settings
from app.main import create_app


def test_healthz_and_readyz_answer_on_embedded_sqlite(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path, pipeline_processes=0))
    with TestClient(app) as client:
        assert client.get("/healthz").json()["status"] == "ok"
        assert client.get("/readyz").json()["status"] == "ok"
        assert client.get("/openapi.json").status_code == 200
    assert (tmp_path / "poleimage.db").exists()


def test_readyz_reports_unreachable_database(tmp_path: Path) -> None:
    app = create_app(
        Settings(
            data_dir=tmp_path,
            database_url="postgresql+psycopg://nobody@127.0.0.1:1/none",
            pipeline_processes=0,
        )
    )
    with TestClient(app) as client:
        res = client.get("/readyz")
    assert res.status_code == 503 and res.json()["status"] == "unavailable"
