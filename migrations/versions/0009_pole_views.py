"""Each sensor's view of a pole: the summed descriptors of its observations by that sensor, which
identification compares a scan of that sensor with (app.core.models.PoleView).

Empty at first: the views fill as robots are identified; until a sensor has seen a pole, its scans are
compared with the pole's reference, as before.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-24
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "pole_views",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("pole_id", sa.Integer(), sa.ForeignKey("poles.id"), nullable=False),
        sa.Column("sensor", sa.String(32), nullable=False),
        sa.Column("encoder_version", sa.String(100), sa.ForeignKey("encoder_versions.id"), nullable=False),
        sa.Column("observations", sa.Integer(), nullable=False),
        sa.Column("descriptor_sum", sa.LargeBinary(), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.UniqueConstraint("pole_id", "sensor", "encoder_version", name="uq_pole_view"),
    )
    op.create_index("ix_pole_views_pole_id", "pole_views", ["pole_id"])


def downgrade() -> None:
    op.drop_index("ix_pole_views_pole_id", table_name="pole_views")
    op.drop_table("pole_views")
