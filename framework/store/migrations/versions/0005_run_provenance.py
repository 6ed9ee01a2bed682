"""runs.provenance: the code and environment that computed a run (issue 13).

A JSON object: ``code`` (each component's distribution, version and source hash, also
part of the run's key), ``packages`` (versions), ``git`` (the checkout's commit),
``python`` and ``platform``. Runs recorded before this revision have none (NULL).

Revision ID: 0005
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"


def upgrade() -> None:
    columns = {c["name"] for c in sa.inspect(op.get_bind()).get_columns("runs")}
    if "provenance" not in columns:
        with op.batch_alter_table("runs") as batch:
            batch.add_column(sa.Column("provenance", sa.Text, nullable=True))
