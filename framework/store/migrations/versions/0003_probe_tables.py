"""probe_runs, probe_results, probe_artifacts: the probe suite's tables (issue 11).

Revision ID: 0003
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"


def missing(table: str) -> bool:
    """Databases written since issue 11 but before this revision already hold these."""
    return not sa.inspect(op.get_bind()).has_table(table)


def upgrade() -> None:
    if missing("probe_runs"):
        op.create_table(
            "probe_runs",
            sa.Column("id", sa.Integer, primary_key=True),
            sa.Column("run_key", sa.String(64), nullable=False, index=True),
            sa.Column("probe", sa.String(200), nullable=False),
            sa.Column("key", sa.String(64), nullable=False),
            sa.Column("config", sa.Text, nullable=False),
            sa.Column("status", sa.String(16), nullable=False),
            sa.Column("error", sa.Text),
            sa.Column("started_at", sa.DateTime(timezone=True)),
            sa.Column("finished_at", sa.DateTime(timezone=True)),
            sa.Column("duration_s", sa.Float),
            sa.UniqueConstraint("run_key", "key"),
            sa.CheckConstraint("status IN ('running', 'finished', 'failed')", name="probe_status"),
        )
    if missing("probe_results"):
        op.create_table(
            "probe_results",
            sa.Column("id", sa.Integer, primary_key=True),
            sa.Column("probe_run_id", sa.Integer, sa.ForeignKey("probe_runs.id"), nullable=False, index=True),
            sa.Column("run_key", sa.String(64), nullable=False),
            sa.Column("probe", sa.String(200), nullable=False),
            sa.Column("probe_key", sa.String(64), nullable=False),
            sa.Column("unit", sa.Integer, nullable=False),
            sa.Column("layer", sa.String(64), nullable=False),
            sa.Column("side", sa.String(16), nullable=False),
            sa.Column("condition", sa.String(200), nullable=False),
            sa.Column("step", sa.Integer, nullable=False),
            sa.Column("name", sa.String(200), nullable=False),
            sa.Column("value", sa.Float),
        )
    if missing("probe_artifacts"):
        op.create_table(
            "probe_artifacts",
            sa.Column("id", sa.Integer, primary_key=True),
            sa.Column("probe_run_id", sa.Integer, sa.ForeignKey("probe_runs.id"), nullable=False, index=True),
            sa.Column("name", sa.String(200), nullable=False),
            sa.Column("path", sa.Text, nullable=False),
            sa.Column("sha256", sa.String(64), nullable=False),
            sa.Column("bytes", sa.Integer, nullable=False),
        )
