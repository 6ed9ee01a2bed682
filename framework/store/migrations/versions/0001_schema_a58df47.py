"""The schema as of commit a58df47: studies, study_runs, runs, params, metrics, artifacts.

Revision ID: 0001
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None


def missing(table: str) -> bool:
    """Databases written before migrations existed already hold some of these tables."""
    return not sa.inspect(op.get_bind()).has_table(table)


def upgrade() -> None:
    if missing("studies"):
        op.create_table(
            "studies",
            sa.Column("id", sa.Integer, primary_key=True),
            sa.Column("name", sa.String(200), nullable=False, unique=True),
            sa.Column("description", sa.Text, nullable=False),
            sa.Column("path", sa.Text, nullable=False),
            sa.Column("reference", sa.Text, nullable=False),
            sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        )
    if missing("study_runs"):
        op.create_table(
            "study_runs",
            sa.Column("study_id", sa.Integer, sa.ForeignKey("studies.id"), primary_key=True),
            sa.Column("key", sa.String(64), primary_key=True),
            sa.Column("position", sa.Integer, nullable=False),
        )
    if missing("runs"):
        op.create_table(
            "runs",
            sa.Column("id", sa.Integer, primary_key=True),
            sa.Column("study_id", sa.Integer, sa.ForeignKey("studies.id"), nullable=False, index=True),
            sa.Column("key", sa.String(64), nullable=False),
            sa.Column("label", sa.String(200)),
            sa.Column("status", sa.String(16), nullable=False),
            sa.Column("seed", sa.Integer, nullable=False),
            sa.Column("config", sa.Text, nullable=False),
            sa.Column("started_at", sa.DateTime(timezone=True)),
            sa.Column("finished_at", sa.DateTime(timezone=True)),
            sa.Column("duration_s", sa.Float),
            sa.Column("error", sa.Text),
            sa.UniqueConstraint("study_id", "key"),
            sa.CheckConstraint("status IN ('running', 'finished', 'failed')", name="run_status"),
        )
    if missing("params"):
        op.create_table(
            "params",
            sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id"), primary_key=True),
            sa.Column("key", sa.String(200), primary_key=True),
            sa.Column("value", sa.Text, nullable=False),
        )
    if missing("metrics"):
        op.create_table(
            "metrics",
            sa.Column("id", sa.Integer, primary_key=True),
            sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id"), nullable=False, index=True),
            sa.Column("name", sa.String(200), nullable=False),
            sa.Column("step", sa.Integer, nullable=False),
            sa.Column("value", sa.Float),
        )
    if missing("artifacts"):
        op.create_table(
            "artifacts",
            sa.Column("id", sa.Integer, primary_key=True),
            sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id"), nullable=False, index=True),
            sa.Column("name", sa.String(200), nullable=False),
            sa.Column("path", sa.Text, nullable=False),
            sa.Column("sha256", sa.String(64), nullable=False),
            sa.Column("bytes", sa.Integer, nullable=False),
        )
