"""A scan's frame number in its session (as the robot numbered it), so that tracking a robot without a pose
prior knows how many scans passed since its last posed one, whatever order they were uploaded in.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-17
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # None where unknown: scans stored before, robots that do not say
    with op.batch_alter_table("scans") as batch:
        batch.add_column(sa.Column("frame", sa.Integer(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("scans", recreate="never") as batch:
        batch.drop_column("frame")
