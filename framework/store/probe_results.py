"""Reading probe results: the tidy rows of the ``probe_results`` table
(:class:`~callosum.framework.store.schema.ProbeResultRow`), which
``framework/probes/store.py`` writes. Readers never create the probe tables: a database
older than they are, or read-only, just has no probe results."""

from __future__ import annotations

from collections.abc import Iterable

import pandas as pd
from sqlalchemy import Engine, inspect, select

from callosum.framework.store.schema import ProbeResultRow, ProbeRunRow

RESULT_COLUMNS = ["run", "probe", "probe_key", "unit", "layer", "side", "condition", "step", "name", "value"]


def has_probe_tables(engine: Engine) -> bool:
    """Whether the probe tables exist: readers never create them (a database may be
    read-only, or older than they are), they just find no probe results."""
    return inspect(engine).has_table(ProbeRunRow.__tablename__)


def probe_frame(
    engine: Engine, run_keys: Iterable[str], probe: str | None = None, keys: Iterable[str] | None = None
) -> pd.DataFrame:
    """Tidy rows of the finished probe runs on these runs (columns :data:`RESULT_COLUMNS`;
    only probe configs ``keys`` when given)."""
    if not has_probe_tables(engine):
        return pd.DataFrame(columns=RESULT_COLUMNS).astype({"unit": "int64", "step": "int64", "value": "float64"})
    query = (
        select(
            ProbeResultRow.run_key,
            ProbeResultRow.probe,
            ProbeResultRow.probe_key,
            ProbeResultRow.unit,
            ProbeResultRow.layer,
            ProbeResultRow.side,
            ProbeResultRow.condition,
            ProbeResultRow.step,
            ProbeResultRow.name,
            ProbeResultRow.value,
        )
        .join(ProbeRunRow)
        .where(ProbeRunRow.status == "finished", ProbeRunRow.run_key.in_(list(run_keys)))
        .order_by(ProbeResultRow.id)
    )
    if probe is not None:
        query = query.where(ProbeRunRow.probe == probe)
    if keys is not None:
        query = query.where(ProbeRunRow.key.in_(list(keys)))
    with engine.connect() as connection:  # Core rows, taken column by column: pandas reads them fast
        columns = list(zip(*connection.execute(query).fetchall()))
    out = pd.DataFrame(dict(zip(RESULT_COLUMNS, columns)) if columns else None, columns=RESULT_COLUMNS)
    return out.astype({"unit": "int64", "step": "int64", "value": "float64"})
