from pathlib import Path

from fastapi.testclient import TestClient

from app.core.settings import Settings, settings_table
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


def test_the_icon_is_served_and_every_route_is_counted_by_its_name(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path, pipeline_processes=0))
    with TestClient(app) as client:
        icon = client.get("/favicon.ico")
        assert icon.status_code == 200 and icon.headers["content-type"] == "image/x-icon"
        assert icon.content[:4] == b"\x00\x00\x01\x00"  # an ICO file's header
        for path in ("/docs", "/openapi.json", "/redoc", "/console/static/console.css"):
            assert client.get(path).status_code == 200, path
        assert client.get("/no/such/page").status_code == 404
        text = client.get("/metrics").text
    counted = {
        line.split('route="')[1].split('"')[0]
        for line in text.splitlines()
        if line.startswith("poleimage_http_requests_total{")
    }
    assert {"/favicon.ico", "/docs", "/openapi.json", "/redoc", "/console/static", "unmatched"} <= counted


def test_the_readme_lists_every_setting_as_the_code_has_it() -> None:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    table = readme.split("<!-- settings: made by `poleimage settings` -->\n")[1].split(
        "\n<!-- /settings -->"
    )[0]
    assert table == settings_table()
    assert all(f"`POLEIMAGE_{name.upper()}`" in table for name in Settings.model_fields)


def test_the_console_secret_outlives_a_restart(tmp_path: Path) -> None:
    first = Settings(data_dir=tmp_path / "d").resolved_console_secret()
    assert len(first) == 64 and (tmp_path / "d" / "console.secret").stat().st_mode & 0o777 == 0o600
    assert Settings(data_dir=tmp_path / "d").resolved_console_secret() == first  # the next start, the same
    assert Settings(data_dir=tmp_path / "e").resolved_console_secret() != first
    assert Settings(data_dir=tmp_path / "d", console_secret="shared").resolved_console_secret() == b"shared"
