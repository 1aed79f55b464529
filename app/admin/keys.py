"""API keys: issued and revoked with their audit entries, one transaction each. Kept apart from the rest of
the administration so that ``poleimage keys`` needs the store only (no torch, no models: it starts in
a second)."""

from __future__ import annotations

from sqlalchemy.orm import Session

from app.core.audit import audit
from app.core.models import ApiKey
from app.core.security import create_key, revoke_key


def issue_key(db: Session, actor: str, name: str, role: str) -> tuple[ApiKey, str]:
    """A new API key and its audit entry, committed: the row and the plain key (shown once, never stored)."""
    row, plain = create_key(db, name, role)
    audit(db, actor, "key-create", f"key:{row.id}", name=row.name, role=row.role)
    db.commit()
    return row, plain


def withdraw_key(db: Session, actor: str, key_id: int) -> ApiKey:
    """Revoke a key (it stops working at once) and audit it, committed; NotFoundError for no such key."""
    row = revoke_key(db, key_id)
    audit(db, actor, "key-revoke", f"key:{row.id}", name=row.name)
    db.commit()
    return row
