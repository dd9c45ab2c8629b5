"""sessions.consecutive_halts: the safety halts in a row since the session's last completed iteration

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-21 10:00:00.000000

A halted iteration is not stored (the learner did not learn from it), so the count of halts in a
row lived only in the runner's memory: a session resumed after a restart allowed three more. The
runner now writes it on every halt and zeroes it with every completed iteration; a resume carries
it into the run (``SessionRun.consecutive_halts``), which also keys the retry's random draws.
Existing sessions read 0 (the server default): nothing was recorded for them.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | Sequence[str] | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.add_column(sa.Column("consecutive_halts", sa.Integer(), server_default="0", nullable=False))


def downgrade() -> None:
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.drop_column("consecutive_halts")
