"""The audit log: who did what to what, and when. Every domain writes its entries here (flushed with the
caller's transaction, never committed on their own)."""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from app.core.models import AuditEntry


def audit(db: Session, actor: str, action: str, target: str, **detail: Any) -> None:
    """One entry: ``actor`` did ``action`` (``key-create``, ``accept``, ``calibrate``...) to ``target``
    (``key:3``, ``change:12``...), with what else is worth keeping."""
    db.add(AuditEntry(actor=actor, action=action, target=target, detail=detail))
