"""Console sessions: a cookie ``key_id.expiry.signature`` (HMAC-SHA256 with the service's secret), checked
against the key on every request, so revoking a key ends its sessions; CSRF tokens derived from it."""

from __future__ import annotations

import hashlib
import hmac
import time
from dataclasses import dataclass

from fastapi import Request
from sqlalchemy.orm import Session

from app.core.models import ApiKey
from app.core.security import RANK, Principal

COOKIE = "poleimage_console"
LIFETIME_S = 12 * 3600


class SignInRequiredError(Exception):
    """No valid console session: the page sends the browser to the sign-in form."""


@dataclass(frozen=True)
class ConsoleSession:
    principal: Principal
    cookie: str
    csrf: str


def _sign(secret: bytes, payload: str) -> str:
    return hmac.new(secret, payload.encode(), hashlib.sha256).hexdigest()


def make_cookie(secret: bytes, key_id: int, now: float | None = None) -> str:
    payload = f"{key_id}.{int((now or time.time()) + LIFETIME_S)}"
    return f"{payload}.{_sign(secret, payload)}"


def csrf_token(secret: bytes, cookie: str) -> str:
    return _sign(secret, f"csrf.{cookie}")[:32]


def csrf_ok(secret: bytes, cookie: str, token: str) -> bool:
    return hmac.compare_digest(token.encode(), csrf_token(secret, cookie).encode())


def session_of(request: Request, db: Session, secret: bytes) -> ConsoleSession:
    cookie = request.cookies.get(COOKIE, "")
    parts = cookie.split(".")
    if len(parts) != 3 or not (
        parts[0].isascii() and parts[0].isdigit() and parts[1].isascii() and parts[1].isdigit()
    ):
        raise SignInRequiredError
    if len(parts[2]) != 64 or any(c not in "0123456789abcdef" for c in parts[2]):
        raise SignInRequiredError
    payload = f"{parts[0]}.{parts[1]}"
    if not hmac.compare_digest(parts[2], _sign(secret, payload)) or int(parts[1]) < time.time():
        raise SignInRequiredError
    key = db.get(ApiKey, int(parts[0]))
    if key is None or key.revoked_at is not None or RANK[key.role] < RANK["operator"]:
        raise SignInRequiredError
    return ConsoleSession(Principal(key.id, key.name, key.role), cookie, csrf_token(secret, cookie))


def same_origin(request: Request) -> bool:
    """A form post must come from this site's own pages (or say nothing of where it came from)."""
    origin = request.headers.get("origin") or request.headers.get("referer")
    if not origin:
        return True
    host = request.headers.get("host", "")
    return origin.split("://", 1)[-1].split("/", 1)[0] == host
