"""run_claims: the driver computing a run, its attempt and heartbeat (issue 12).

Revision ID: 0002
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"


def upgrade() -> None:
    if not sa.inspect(op.get_bind()).has_table("run_claims"):
        op.create_table(
            "run_claims",
            sa.Column("study_id", sa.Integer, sa.ForeignKey("studies.id"), primary_key=True),
            sa.Column("key", sa.String(64), primary_key=True),
            sa.Column("owner", sa.String(200), nullable=False),
            sa.Column("attempt", sa.String(32), nullable=False),
            sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=False),
        )
