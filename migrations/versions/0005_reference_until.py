"""Which observations made a pole's reference, apart from which were judged: a calibration leaves out the
first (they match the reference too well) but reads the passes of a change withdrawn or rejected since, the
false alarms its thresholds must hold. Until now both were ``judged_until``, so every false alarm an operator
rejected or later passes withdrew left the next calibration, which then set its thresholds too low.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("poles") as batch:
        batch.add_column(sa.Column("reference_until", sa.Integer(), nullable=False, server_default="0"))
    # what was known: the observations judged so far, which include those that made the reference
    op.execute("UPDATE poles SET reference_until = judged_until")


def downgrade() -> None:
    with op.batch_alter_table("poles", recreate="never") as batch:
        batch.drop_column("reference_until")
