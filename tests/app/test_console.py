"""The operator console in a real browser: Debian's chromium driven by Playwright, against the real app served
by uvicorn on a real SQLite file. Screenshots of each page go to var/test-artifacts/console/."""

from __future__ import annotations

import json
import math
import re
import shutil
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI
from playwright.sync_api import Page, Route

from app.core.security import create_key
from app.core.settings import Settings
from app.main import create_app
from poleimage.sim import Dataset
from tests.conftest import Drive

ARTIFACTS = Path(__file__).resolve().parents[2] / "var" / "test-artifacts" / "console"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@dataclass
class Live:
    url: str
    robot: str
    operator: str


# a false pole the map drive sees: the returns of a real pole's shaft, pasted into each scan at GHOST_XY
# (world, in the street, 9 m from any pole) and a quarter of a metre off at random each time, as a reflection
# in a shop window wanders from scan to scan
GHOST_XY = (50.0, 76.0)
GHOST_OF = (63.43, 71.02)  # the real pole it copies
GHOST_JITTER_M = 0.25


def _ghosted(ds: Dataset, i: int, rng: np.random.Generator) -> bytes:
    pts = np.fromfile(ds.sessions[0].scan_path(i), np.float32).reshape(-1, 4)
    pose = ds.sessions[0].poses[i]
    src = min(ds.sessions[0].poles, key=lambda g: math.hypot(g.x - GHOST_OF[0], g.y - GHOST_OF[1]))
    world = pts[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    rel = world - np.array([src.x, src.y, src.z])
    shaft = (np.hypot(rel[:, 0], rel[:, 1]) <= src.radius + 0.15) & (rel[:, 2] > 0.05)
    shift = np.array([GHOST_XY[0] - src.x, GHOST_XY[1] - src.y]) + rng.normal(0.0, GHOST_JITTER_M, 2)
    ghost = pts[shaft].copy()
    ghost[:, :3] = ((world[shaft] + np.r_[shift, 0.0] - pose[:3, 3]) @ pose[:3, :3]).astype(np.float32)
    return np.vstack([pts, ghost]).tobytes()


@contextmanager
def _serve(app: FastAPI) -> Iterator[str]:
    """The app on a real uvicorn server on a free port; yields its URL."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        assert time.monotonic() < deadline, "the server did not start"
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def _keys(app: FastAPI) -> tuple[str, str]:
    with app.state.service.writes() as db:
        robot, operator = (create_key(db, r, r)[1] for r in ("robot", "operator"))
        db.commit()
    return robot, operator


def _upload(http: httpx.Client, robot: str, content: bytes, meta: dict[str, object]) -> None:
    res = http.post(
        "/v1/scans",
        files={"file": ("s.bin", content)},
        data={"metadata": json.dumps(meta)},
        headers={"Authorization": f"Bearer {robot}"},
    )
    assert res.status_code == 201, res.text


@pytest.fixture(scope="module")
def live(
    tmp_path_factory: pytest.TempPathFactory, small_dataset: Dataset, small_drive: Drive
) -> Iterator[Live]:
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("console"), pipeline_processes=0))
    with _serve(app) as url:
        robot, operator = _keys(app)
        rng = np.random.default_rng(3)
        with httpx.Client(base_url=url, timeout=60) as http:
            for i in range(16):  # a stretch of map drive: a handful of proposed new poles, and a false one
                _upload(http, robot, _ghosted(small_dataset, i, rng), small_drive.meta(0, i))
        yield Live(url, robot, operator)


@pytest.fixture
def page(live: Live) -> Iterator[Page]:
    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (scripts/setup.sh installs it)")
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        pg = browser.new_page(viewport={"width": 1280, "height": 900})
        yield pg
        browser.close()


def _sign_in(page: Page, live: Live, key: str) -> None:
    page.goto(f"{live.url}/console/signin")
    page.fill("#key", key)
    page.click("#signin")


def _group(pattern: str, text: str) -> str:
    """The first group of ``pattern`` in ``text`` (failing the test where it does not occur)."""
    m = re.search(pattern, text)
    assert m is not None, (pattern, text)
    return m[1]


def _images_loaded(page: Page) -> list[int]:
    widths: list[int] = page.eval_on_selector_all(
        "img.evidence", "els => els.map(e => e.complete ? e.naturalWidth : 0)"
    )
    return widths


def test_a_robot_key_cannot_sign_in(page: Page, live: Live) -> None:
    page.goto(f"{live.url}/console/signin")
    page.screenshot(path=str(ARTIFACTS / "signin.png"))
    _sign_in(page, live, live.robot)
    assert "/console/signin" in page.url
    assert "the console is for operators" in page.inner_text(".msg")
    page.goto(f"{live.url}/console")
    assert page.url.endswith("/console/signin")


def test_the_review_page_tells_a_false_pole_from_a_real_one(page: Page, live: Live) -> None:
    pg = page
    _sign_in(pg, live, live.operator)
    pending = _api(live, "/v1/changes", status="pending", kind="new")["data"]

    def off_ghost(change: dict[str, object]) -> float:
        pole = _api(live, f"/v1/poles/{change['pole_id']}")
        return math.hypot(float(pole["x"]) - GHOST_XY[0], float(pole["y"]) - GHOST_XY[1])

    ghost = min(pending, key=off_ghost)
    assert off_ghost(ghost) < 0.5
    real = [c for c in pending if c["id"] != ghost["id"]]
    assert len(real) >= 4

    def review(change_id: int) -> float:
        """The review page of a proposed new pole: every picture drawn, the side view among them, no
        difference image (nothing to compare with), and how far its sightings scatter."""
        pg.goto(f"{live.url}/console/changes/{change_id}")
        pg.wait_for_load_state("networkidle")
        assert all(w > 0 for w in _images_loaded(pg))
        alts = pg.eval_on_selector_all("img.evidence", "els => els.map(e => e.alt)")
        assert alts == ["observed", "top view", "side view"], alts
        assert "no reference in the map to compare with" in pg.inner_text("#no-difference")
        said = pg.inner_text("#candidate")
        return float(_group(r"its sightings lie (\d+\.\d\d) m from their mean", said))

    scatter = review(int(ghost["id"]))
    pg.screenshot(path=str(ARTIFACTS / "review_false_pole.png"), full_page=True)
    steady = [review(int(c["id"])) for c in real]
    pg.screenshot(path=str(ARTIFACTS / "review_real_pole.png"), full_page=True)
    # a pole stands still; the reflection wandered a quarter of a metre each way
    assert scatter >= 0.15 and max(steady) <= 0.05, (scatter, steady)


@pytest.fixture(scope="module")
def tilted(tmp_path_factory: pytest.TempPathFactory, small_drive: Drive) -> Iterator[Live]:
    """A real change to review: the map drive mapped, then a pass by one of its poles tilted."""
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("tilted"), pipeline_processes=0))
    drive, ds = small_drive, small_drive.ds
    with _serve(app) as url:
        robot, operator = _keys(app)
        with httpx.Client(base_url=url, timeout=60) as http:
            for i in range(drive.map_scans):
                _upload(http, robot, drive.scan(0, i), drive.meta(0, i))
            res = http.post("/v1/changes/accept", json={"kind": "new"}, headers={"X-API-Key": operator})
            assert res.status_code == 200, res.text
            sensor = ds.sessions[0].poses[0][:2, 3]
            mapped = http.get("/v1/map", headers={"X-API-Key": robot}).json()["poles"]
            pole = min(mapped, key=lambda p: math.hypot(p["x"] - sensor[0], p["y"] - sensor[1]))
            for i in drive.tilt_pass:
                content = drive.sheared(i, (pole["x"], pole["y"], pole["z"]), drive.tilt_deg)
                _upload(http, robot, content, {**drive.meta(0, i), "session": "tilted-1"})
        yield Live(url, robot, operator)


def test_the_review_page_of_a_real_change_shows_what_changed(page: Page, tilted: Live) -> None:
    pg = page
    _sign_in(pg, tilted, tilted.operator)
    (tilt,) = _api(tilted, "/v1/changes", status="pending", kind="tilted")["data"]
    pg.goto(f"{tilted.url}/console/changes/{tilt['id']}")
    pg.wait_for_load_state("networkidle")
    assert all(w > 0 for w in _images_loaded(pg))
    alts = pg.eval_on_selector_all("img.evidence", "els => els.map(e => e.alt)")
    # the pass's axes against the map's, the Pole-Images and their difference, the drift, the points
    assert alts == ["evidence", "reference", "observed", "difference", "drift", "top view", "side view"], alts
    said = pg.inner_text("#tilt")
    change = float(_group(r"leans (\d+\.\d)° off its axis in the map", said))
    assert abs(change - tilt["evidence"]["change_deg"]) < 0.05 and change > 5.0, said
    # the side view is of the latest sighting that measured the lean: one of the tilted pass's
    side = pg.locator("img[alt='side view']").get_attribute("src")
    assert side is not None
    obs = int(side.split("/")[-2])
    scan = _api(tilted, f"/v1/observations/{obs}")["scan_id"]
    assert _api(tilted, f"/v1/scans/{scan}")["session"] == "tilted-1"
    pg.screenshot(path=str(ARTIFACTS / "review_tilted.png"), full_page=True)


def test_operator_reviews_accepts_and_rejects(page: Page, live: Live) -> None:
    pg = page
    _sign_in(pg, live, live.operator)
    assert pg.url.endswith("/console")
    assert pg.inner_text("#map-version") == "0"
    pending = int(pg.inner_text("#pending-total"))
    assert pending >= 2
    pg.screenshot(path=str(ARTIFACTS / "overview.png"), full_page=True)
    # times with their zone
    assert re.search(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC", pg.inner_text("body"))

    pg.goto(f"{live.url}/console/changes")
    pg.screenshot(path=str(ARTIFACTS / "queue.png"), full_page=True)
    first = pg.inner_text("a.open-change >> nth=0")
    pg.click("a.open-change >> nth=0")
    pg.wait_for_load_state("networkidle")
    widths = _images_loaded(pg)
    assert len(widths) >= 3 and all(w > 0 for w in widths), widths
    # a new pole has no reference: no drift plot, a line that says why
    assert "no reference in the map yet" in pg.inner_text("#no-drift")
    # what tells a real pole from a false one: its sightings, their scatter, height, how upright
    said = pg.inner_text("#candidate")
    assert re.search(r"Seen \d+ times in 1 pass \(1 session\)", said) and "from their mean" in said, said
    assert "Height" in said and ("from the vertical" in said or "never seen well enough" in said), said
    pg.screenshot(path=str(ARTIFACTS / "review.png"), full_page=True)

    pg.fill("#note", "checked on the street view")
    pg.click("#accept")
    pg.wait_for_load_state("networkidle")
    pg.goto(f"{live.url}/console")
    assert pg.inner_text("#map-version") == "1"
    assert int(pg.inner_text("#pending-total")) == pending - 1
    pg.goto(f"{live.url}/console/changes")
    assert first not in pg.eval_on_selector_all("a.open-change", "els => els.map(e => e.textContent)")

    # a rejection with a reason, reached by the keyboard from the queue's first proposal
    pg.click("a.open-change >> nth=0")
    url = pg.url
    pg.fill("#note", "a reflection, not a pole")
    pg.click("body")
    pg.keyboard.press("r")
    pg.wait_for_load_state("networkidle")
    pg.goto(url)
    assert "rejected" in pg.inner_text("#status") and "a reflection" in pg.inner_text("#status")
    pg.goto(f"{live.url}/console")
    assert pg.inner_text("#map-version") == "1"


def test_map_and_pole_pages(page: Page, live: Live) -> None:
    pg = page
    _sign_in(pg, live, live.operator)
    pg.goto(f"{live.url}/console/map")
    assert pg.locator("circle.pole").count() >= 2
    assert pg.locator("polyline.track").count() >= 1
    # the candidates are drawn too, as many as the legend says
    legend = pg.locator(".legend").inner_text()
    shown = int(_group(r"candidate, seen too few times to propose \((\d+)\)", legend))
    assert shown == pg.locator("circle.pole.candidate").count()
    # under the poles the plan view, tiles the service drew from the scans
    tiles = pg.locator("image.plan")
    assert tiles.count() >= 1
    href = tiles.first.get_attribute("href")
    assert href is not None
    tile = pg.request.get(live.url + href)
    assert tile.status == 200 and tile.headers["content-type"] == "image/png"
    # no map origin in this service: the arrow names the frame's +y, not north
    assert pg.locator("#north").inner_text().replace("\n", "") == "▲+y"

    def scale() -> tuple[str, float]:
        text = pg.locator("#scale-text").inner_text()
        box = pg.locator("#scale-bar").bounding_box()
        assert box is not None
        bar = box["width"]
        assert re.fullmatch(r"[125]0* k?m", text), text
        assert 40 <= bar <= 124, bar  # a round length, as long as fits 120 pixels (and its border)
        return text, bar

    before = scale()
    box = pg.locator("#map").get_attribute("viewBox")
    pg.mouse.move(600, 400)
    pg.mouse.wheel(0, -300)
    assert pg.locator("#map").get_attribute("viewBox") != box
    assert scale() != before  # zoomed in: the bar says fewer metres or takes more pixels
    pg.screenshot(path=str(ARTIFACTS / "map.png"), full_page=True)
    href = pg.locator("a:has(circle.pole)").first.get_attribute("href")
    pg.locator("circle.pole").first.dispatch_event("click")
    pg.wait_for_url(f"{live.url}{href}")
    assert pg.locator("#timeline li").count() >= 3
    assert all(w > 0 for w in _images_loaded(pg))
    pg.screenshot(path=str(ARTIFACTS / "pole.png"), full_page=True)


def test_a_decision_without_the_csrf_token_or_from_another_site_is_refused(live: Live) -> None:
    with httpx.Client(base_url=live.url, timeout=30, follow_redirects=False) as http:
        res = http.post("/console/signin", data={"key": live.operator})
        assert res.status_code == 303 and "poleimage_console" in res.cookies
        pending = httpx.get(
            f"{live.url}/v1/changes",
            params={"status": "pending"},
            headers={"Authorization": f"Bearer {live.robot}"},
        ).json()["data"]
        cid = pending[0]["id"]
        forged = http.post(f"/console/changes/{cid}/decide", data={"action": "accept", "note": "x"})
        assert forged.status_code == 403 and "CSRF" in forged.text
        assert forged.headers["content-type"].startswith("text/html")  # the console's own error page
        page = http.get(f"/console/changes/{cid}").text
        token = page.split('name="csrf" value="')[1].split('"')[0]
        elsewhere = http.post(
            f"/console/changes/{cid}/decide",
            data={"action": "accept", "note": "x", "csrf": token},
            headers={"Origin": "http://evil.example"},
        )
        assert elsewhere.status_code == 403
        other = http.post(
            "/console/signin", data={"key": live.operator}, headers={"Origin": "http://evil.example"}
        )
        assert "another site" in other.text
        still = httpx.get(
            f"{live.url}/v1/changes/{cid}", headers={"Authorization": f"Bearer {live.robot}"}
        ).json()
        assert still["status"] == "pending"


def test_a_forged_or_garbled_session_cookie_sends_to_sign_in(live: Live) -> None:
    for cookie in ("1.2.\u00e9", "1.9999999999.abc", "x.y.z", "1." + "9" * 12 + "." + "0" * 64):
        res = httpx.get(
            f"{live.url}/console",
            headers=[(b"Cookie", f"poleimage_console={cookie}".encode())],
            follow_redirects=False,
        )
        assert res.status_code == 303 and res.headers["location"] == "/console/signin", cookie


def _api(live: Live, path: str, **params: Any) -> Any:
    res = httpx.get(f"{live.url}{path}", params=params, headers={"Authorization": f"Bearer {live.robot}"})
    return res.json()


def test_batch_review_rejects_and_accepts_the_ticked_ones(page: Page, live: Live) -> None:
    pg = page
    _sign_in(pg, live, live.operator)
    version = _api(live, "/v1/map/versions")["count"]
    pending = [c["id"] for c in _api(live, "/v1/changes", status="pending")["data"]]
    assert len(pending) >= 4, pending
    pg.goto(f"{live.url}/console/changes")
    pg.check(f"input.pick[value='{pending[0]}']")
    pg.check(f"input.pick[value='{pending[1]}']")
    assert pg.inner_text("#picked") == "2 ticked"
    pg.click("#reject-selected")  # no reason: refused, nothing decided
    assert "reason" in pg.inner_text(".msg")
    assert _api(live, f"/v1/changes/{pending[0]}")["status"] == "pending"
    pg.check(f"input.pick[value='{pending[0]}']")
    pg.check(f"input.pick[value='{pending[1]}']")
    pg.fill("#batch-note", "two halves of one tree")
    pg.click("#reject-selected")
    assert pg.inner_text(".msg") == "2 proposals rejected"
    for cid in pending[:2]:
        got = _api(live, f"/v1/changes/{cid}")
        assert (got["status"], got["decision_note"]) == ("rejected", "two halves of one tree")
    pg.check("#select-all")
    ticked = pg.locator("input.pick:checked").count()
    assert ticked == len(pending) - 2
    pg.screenshot(path=str(ARTIFACTS / "queue_batch.png"), full_page=True)
    pg.click("#accept-selected")
    assert pg.inner_text(".msg") == f"{ticked} proposals accepted"
    assert pg.locator("#queue-empty").count() == 1
    versions = _api(live, "/v1/map/versions")
    assert versions["count"] == version + 1  # the batch is one map version


def test_pole_timeline_pages_and_error_pages(page: Page, live: Live, monkeypatch: pytest.MonkeyPatch) -> None:
    import app.console.service as console

    monkeypatch.setattr(console, "TIMELINE_PAGE", 3)
    pg = page
    _sign_in(pg, live, live.operator)
    poles = _api(live, "/v1/poles", limit=1000)["data"]
    pole = max(poles, key=lambda p: p["observation_count"])
    assert pole["observation_count"] >= 4
    pg.goto(f"{live.url}/console/poles/{pole['id']}")
    first = pg.eval_on_selector_all("#timeline li.observation", "els => els.map(e => e.textContent)")
    assert len(first) == 3
    pg.click("#older")
    assert pg.url.endswith("?page=1")
    second = pg.eval_on_selector_all("#timeline li.observation", "els => els.map(e => e.textContent)")
    assert 1 <= len(second) <= 3
    assert pg.locator("#newer").count() == 1
    pages = -(-int(pole["observation_count"]) // 3)
    pg.goto(f"{live.url}/console/poles/{pole['id']}?page={pages - 1}")
    assert pg.locator("#older").count() == 0
    # errors are pages of the console, not JSON
    res = pg.goto(f"{live.url}/console/changes/987654")
    assert res is not None and res.status == 404
    assert pg.inner_text("#error-title") == "Not found"
    res = pg.goto(f"{live.url}/console/poles/{pole['id']}?page=-1")
    assert res is not None and res.status == 422 and "page" in pg.inner_text("#error-detail")
    pg.screenshot(path=str(ARTIFACTS / "error.png"), full_page=True)


def test_the_api_documentation_renders_without_internet(page: Page, live: Live) -> None:
    # every request that leaves the service is refused, as on a depot's LAN without internet
    outside: list[str] = []

    def local_only(route: Route) -> None:
        url = route.request.url
        if url.startswith(live.url):
            route.continue_()
        else:
            outside.append(url)
            route.abort()

    page.route("**/*", local_only)
    page.goto(f"{live.url}/docs")
    page.wait_for_selector(".swagger-ui .info .title", timeout=30_000)
    assert "poleimage" in page.inner_text(".swagger-ui .info .title")
    page.wait_for_selector('.opblock-summary-path[data-path="/v1/scans"]', timeout=30_000)
    page.screenshot(path=str(ARTIFACTS / "docs.png"))
    page.goto(f"{live.url}/redoc")
    page.wait_for_selector("h1", timeout=30_000)
    assert "poleimage" in page.inner_text("h1")
    page.screenshot(path=str(ARTIFACTS / "redoc.png"))
    # the one outside request: ReDoc's footer logo, which it hides when it does not load
    assert set(outside) <= {"https://cdn.redoc.ly/redoc/logo-mini.svg"}, outside
