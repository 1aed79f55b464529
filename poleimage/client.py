"""The HTTP client of the service, for robots and operators (httpx).

``Client(base_url, key)`` talks to a running server; ``Client.over(http, key)`` reuses an httpx client (a
test client, or one connection pool for several keys). Errors answer as ``ServiceError`` with the status
code and the server's message.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import httpx

from poleimage.errors import PoleImageError

logger = logging.getLogger(__name__)
RETRY_STATUS = {429, 502, 503, 504}


class ServiceError(PoleImageError):
    """The service answered an error: ``status`` and its ``detail``."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(f"{status}: {detail}")
        self.status = status
        self.detail = detail


class Client:
    """One API key's view of the service."""

    def __init__(self, base_url: str, key: str, timeout_s: float = 60.0, retries: int = 4) -> None:
        self.http = httpx.Client(base_url=base_url, timeout=timeout_s)
        self.key = key
        self.retries = retries

    @classmethod
    def over(cls, http: httpx.Client, key: str, retries: int = 4) -> Client:
        self = cls.__new__(cls)
        self.http, self.key, self.retries = http, key, retries
        return self

    def _request(self, method: str, path: str, **kw: Any) -> httpx.Response:
        headers = {"Authorization": f"Bearer {self.key}", **kw.pop("headers", {})}
        delay = 0.2
        for attempt in range(self.retries + 1):
            try:
                res = self.http.request(method, path, headers=headers, **kw)
            except httpx.TransportError as e:
                if attempt == self.retries:
                    raise ServiceError(0, f"{type(e).__name__}: {e}") from e
                logger.warning("%s %s: %s; retrying in %.1f s", method, path, type(e).__name__, delay)
            else:
                if res.status_code not in RETRY_STATUS or attempt == self.retries:
                    if res.status_code >= 400:
                        try:
                            detail = str(res.json().get("detail", res.text))
                        except (ValueError, AttributeError):
                            detail = res.text
                        raise ServiceError(res.status_code, detail)
                    return res
                logger.warning("%s %s answered %d; retrying in %.1f s", method, path, res.status_code, delay)
            time.sleep(delay)
            delay = min(delay * 2, 5.0)
        raise AssertionError("unreachable")

    def get(self, path: str, **params: Any) -> Any:
        return self._request("GET", path, params=params).json()

    def post(self, path: str, body: dict[str, Any]) -> Any:
        return self._request("POST", path, json=body).json()

    def upload_scan(
        self,
        content: bytes,
        filename: str,
        metadata: dict[str, Any],
        idempotency_key: str | None = None,
    ) -> dict[str, Any]:
        """POST /v1/scans; a retry after a lost answer sends the same Idempotency-Key and gets the first
        answer back."""
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
        res = self._request(
            "POST",
            "/v1/scans",
            files={"file": (filename, content)},
            data={"metadata": json.dumps(metadata)},
            headers=headers,
        )
        out: dict[str, Any] = res.json()
        return out

    def upload_file(
        self, path: str | Path, metadata: dict[str, Any], idempotency_key: str | None = None
    ) -> dict[str, Any]:
        p = Path(path)
        return self.upload_scan(p.read_bytes(), p.name, metadata, idempotency_key)

    def every(self, path: str, **params: Any) -> list[dict[str, Any]]:
        """Every row of a paged list (``/v1/changes``, ``/v1/scans``, ``/v1/poles``, ...), all pages."""
        out: list[dict[str, Any]] = []
        while True:
            page = self.get(path, limit=1000, offset=len(out), **params)
            out += page["data"]
            if len(out) >= page["count"] or not page["data"]:
                return out

    def changes(self, **params: Any) -> list[dict[str, Any]]:
        """Every change matching the filters (status, kind, pole_id), all pages."""
        return self.every("/v1/changes", **params)

    def accept(self, change_id: int, note: str = "") -> dict[str, Any]:
        out: dict[str, Any] = self.post(f"/v1/changes/{change_id}/accept", {"note": note})
        return out

    def reject(self, change_id: int, reason: str) -> dict[str, Any]:
        out: dict[str, Any] = self.post(f"/v1/changes/{change_id}/reject", {"reason": reason})
        return out

    def accept_all(self, kind: str, note: str = "") -> dict[str, Any]:
        out: dict[str, Any] = self.post("/v1/changes/accept", {"kind": kind, "note": note})
        return out

    def calibrate(self, false_alarm_rate: float | None = None) -> dict[str, Any]:
        out: dict[str, Any] = self.post("/v1/calibrations", {"false_alarm_rate": false_alarm_rate})
        return out
