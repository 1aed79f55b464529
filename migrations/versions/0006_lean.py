"""A pole's lean: each observation's shaft lean in the world frame, and the reference's in a pole's state,
so that a pole tilted (its surroundings as they were) is proposed as a change of its own kind.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

TABLES = ("observations", "pole_states")


def upgrade() -> None:
    # None where unknown: observations stored before, scans without a pose, shafts seen too little
    for table in TABLES:
        with op.batch_alter_table(table) as batch:
            batch.add_column(sa.Column("lean_x", sa.Float(), nullable=True))
            batch.add_column(sa.Column("lean_y", sa.Float(), nullable=True))


def downgrade() -> None:
    for table in TABLES:
        with op.batch_alter_table(table, recreate="never") as batch:
            batch.drop_column("lean_y")
            batch.drop_column("lean_x")
