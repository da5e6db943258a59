"""a password someone else set (the first-start admin's, an admin's reset) must be changed

Revision ID: 0006
Revises: 0005
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # A plain ADD COLUMN (SQLite has it): a batch copy of the table would drop the
    # expression index of migration 0003.
    op.add_column(
        "users",
        sa.Column(
            "password_change_required", sa.Boolean(), nullable=False, server_default=sa.false()
        ),
    )


def downgrade() -> None:
    # A plain DROP COLUMN too (SQLite >= 3.35): a batch copy would drop and re-create the
    # users table, which the other tables' foreign keys forbid, and lose 0003's index.
    op.drop_column("users", "password_change_required")
