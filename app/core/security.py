"""API keys and roles. A key is shown once when made; the database keeps its SHA-256 only, found by a
non-secret prefix and compared in constant time. Roles rank robot < operator < admin: each may do what the
ranks below it may."""

from __future__ import annotations

import hashlib
import hmac
import logging
import secrets
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.core.errors import (
    INVALID_KEY,
    MISSING_KEY,
    BadInputError,
    ForbiddenError,
    NotFoundError,
    UnauthorizedError,
)
from app.core.models import ROLES, ApiKey

logger = logging.getLogger(__name__)
RANK = {role: i for i, role in enumerate(ROLES)}


@dataclass(frozen=True)
class Principal:
    key_id: int
    name: str
    role: str

    def allows(self, role: str) -> bool:
        return RANK[self.role] >= RANK[role]


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def _parse(key: str) -> str | None:
    """The prefix of a well-formed key ``pik_<prefix>_<secret>``, else None."""
    parts = key.split("_")
    if len(parts) != 3 or parts[0] != "pik" or len(parts[1]) != 8:
        return None
    return parts[1]


def create_key(db: Session, name: str, role: str) -> tuple[ApiKey, str]:
    """A new key: the row (flushed, not committed) and the plain key, which is never stored."""
    if role not in RANK:
        raise BadInputError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    if not name.strip() or len(name) > 100:
        raise BadInputError("key name must be 1-100 characters")
    prefix = secrets.token_hex(4)
    plain = f"pik_{prefix}_{secrets.token_urlsafe(24).replace('_', '-')}"
    row = ApiKey(name=name.strip(), role=role, prefix=prefix, key_hash=hash_key(plain))
    db.add(row)
    db.flush()
    return row, plain


def revoke_key(db: Session, key_id: int) -> ApiKey:
    row = db.get(ApiKey, key_id)
    if row is None:
        raise NotFoundError(f"API key {key_id} does not exist")
    if row.revoked_at is None:
        row.revoked_at = datetime.now(UTC)
    db.flush()
    return row


def authenticate(db: Session, key: str | None) -> Principal:
    if not key:
        raise UnauthorizedError(MISSING_KEY)
    prefix = _parse(key)
    row = db.scalar(select(ApiKey).where(ApiKey.prefix == prefix)) if prefix else None
    if row is None or row.revoked_at is not None or not hmac.compare_digest(row.key_hash, hash_key(key)):
        # who tried, for an operator reading the log: the key's public prefix, never its secret
        why = "no such key" if row is None else ("revoked" if row.revoked_at is not None else "wrong secret")
        logger.warning("refused an API key (prefix %s): %s", prefix or "malformed", why)
        raise UnauthorizedError(INVALID_KEY)
    return Principal(row.id, row.name, row.role)


def require_role(principal: Principal, role: str) -> Principal:
    if not principal.allows(role):
        raise ForbiddenError(
            f"this needs the {role} role; key '{principal.name}' has the {principal.role} role"
        )
    return principal
