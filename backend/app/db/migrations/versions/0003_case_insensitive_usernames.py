"""user names unique regardless of case (``admin`` and ``ADMIN`` cannot both exist)

Revision ID: 0003
Revises: 0002
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    bind = op.get_bind()
    clashes = bind.execute(
        sa.text(
            "SELECT lower(username) AS name, count(*) AS n FROM users "
            "GROUP BY lower(username) HAVING count(*) > 1"
        )
    ).all()
    if clashes:
        names = ", ".join(str(row.name) for row in clashes)
        raise RuntimeError(
            "cannot make user names case-insensitive: these names exist in more than one "
            f"spelling: {names}. Rename or deactivate and rename all but one (PATCH "
            "/api/users/{id} cannot rename: use the database), then start again"
        )
    op.create_index("ix_users_username_lower", "users", [sa.text("lower(username)")], unique=True)


def downgrade() -> None:
    op.drop_index("ix_users_username_lower", table_name="users")
