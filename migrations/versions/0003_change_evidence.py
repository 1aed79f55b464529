"""Change evidence: each observation's votes in its pole's grid and its pass's score, each pole state's
reference votes, and a proposal's region and the verdicts of the passes on it.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("observations") as batch:
        batch.add_column(sa.Column("votes", sa.LargeBinary(), nullable=True))
        batch.add_column(sa.Column("pass_score", sa.Float(), nullable=True))
        batch.add_column(sa.Column("pass_threshold", sa.Float(), nullable=True))
        batch.add_column(sa.Column("pass_exceeds", sa.Boolean(), nullable=True))
    with op.batch_alter_table("pole_states") as batch:
        batch.add_column(sa.Column("votes", sa.LargeBinary(), nullable=True))
    with op.batch_alter_table("changes") as batch:
        batch.add_column(sa.Column("evidence", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("passes", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("support", sa.Integer(), nullable=False, server_default="0"))


def downgrade() -> None:
    # dropped in place (SQLite 3.35 and later): recreating a table would trip the foreign keys into it
    with op.batch_alter_table("changes", recreate="never") as batch:
        batch.drop_column("support")
        batch.drop_column("passes")
        batch.drop_column("evidence")
    with op.batch_alter_table("pole_states", recreate="never") as batch:
        batch.drop_column("votes")
    with op.batch_alter_table("observations", recreate="never") as batch:
        batch.drop_column("pass_exceeds")
        batch.drop_column("pass_threshold")
        batch.drop_column("pass_score")
        batch.drop_column("votes")
