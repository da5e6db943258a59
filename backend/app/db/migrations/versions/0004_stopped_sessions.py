"""stopped sessions: why and how often motion stopped, calibration to redo, end reason

A session that an e-stop or a fault stopped keeps going (state ``stopped``; see
backend.app.sessions.state). The state column needs no change: it is a VARCHAR(16) without a
CHECK constraint (``native_enum=False``), and ``stopped`` fits.

Revision ID: 0004
Revises: 0003
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("therapy_sessions", schema=None) as batch_op:
        batch_op.add_column(sa.Column("stop_reason", sa.String(length=500), nullable=True))
        batch_op.add_column(
            sa.Column("stops", sa.Integer(), nullable=False, server_default=sa.text("0"))
        )
        batch_op.add_column(
            sa.Column("needs_calibration", sa.Boolean(), nullable=False, server_default=sa.false())
        )
        batch_op.add_column(sa.Column("end_reason", sa.String(length=500), nullable=True))


def downgrade() -> None:
    # A stopped session cannot be one of the older schema's states: it ended there.
    op.execute(
        sa.text(
            "UPDATE therapy_sessions SET state = 'aborted', abort_reason = "
            "'stopped when the database was downgraded' WHERE state = 'stopped'"
        )
    )
    with op.batch_alter_table("therapy_sessions", schema=None) as batch_op:
        batch_op.drop_column("end_reason")
        batch_op.drop_column("needs_calibration")
        batch_op.drop_column("stops")
        batch_op.drop_column("stop_reason")
