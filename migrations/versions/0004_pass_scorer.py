"""The scorer of each pass score: a calibration sets thresholds only on the scores of the scorer it will
judge with (the learned change scorer's probabilities and the earlier volumes in m^3 do not mix).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("observations") as batch:
        batch.add_column(sa.Column("pass_scorer", sa.String(length=64), nullable=True))
    # the scores stored before were the volume of the largest region
    op.execute("UPDATE observations SET pass_scorer = 'volume' WHERE pass_score IS NOT NULL")


def downgrade() -> None:
    with op.batch_alter_table("observations", recreate="never") as batch:
        batch.drop_column("pass_scorer")
