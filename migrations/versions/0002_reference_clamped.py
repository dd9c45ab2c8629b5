"""session_iterations.reference_clamped_s: how long the reference was held at the plate's edge

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-20 10:00:00.000000

Existing iterations read 0 (the server default): nothing was recorded for them.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | Sequence[str] | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("session_iterations", schema=None) as batch_op:
        batch_op.add_column(sa.Column("reference_clamped_s", sa.Double(), server_default="0", nullable=False))


def downgrade() -> None:
    with op.batch_alter_table("session_iterations", schema=None) as batch_op:
        batch_op.drop_column("reference_clamped_s")
