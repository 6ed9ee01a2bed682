"""Reading probe results: the tidy rows of the ``probe_results`` table
(:class:`~callosum.framework.store.schema.ProbeResultRow`), which
``framework/probes/store.py`` writes. Readers never create the probe tables: a database
older than they are, or read-only, just has no probe results."""

from __future__ import annotations

from collections.abc import Iterable

import pandas as pd
from sqlalchemy import ColumnElement, Engine, inspect, select

from callosum.framework.store.schema import ProbeResultRow, ProbeRunRow

RESULT_COLUMNS = ["run", "probe", "probe_key", "unit", "layer", "side", "condition", "step", "name", "value"]


def has_probe_tables(engine: Engine) -> bool:
    """Whether the probe tables exist: readers never create them (a database may be
    read-only, or older than they are), they just find no probe results."""
    return inspect(engine).has_table(ProbeRunRow.__tablename__)


def _finished(run_keys: Iterable[str], probe: str | None, keys: Iterable[str] | None) -> list[ColumnElement[bool]]:
    """The ``probe_runs`` filter: finished runs of this probe (any: None) and configs ``keys``."""
    where = [ProbeRunRow.status == "finished", ProbeRunRow.run_key.in_(list(run_keys))]
    if probe is not None:
        where.append(ProbeRunRow.probe == probe)
    if keys is not None:
        where.append(ProbeRunRow.key.in_(list(keys)))
    return where


def probe_frame(
    engine: Engine,
    run_keys: Iterable[str],
    probe: str | None = None,
    keys: Iterable[str] | None = None,
    names: Iterable[str] | None = None,
) -> pd.DataFrame:
    """Tidy rows of the finished probe runs on these runs (columns :data:`RESULT_COLUMNS`;
    only probe configs ``keys`` and quantities ``names`` when given)."""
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
        .where(*_finished(run_keys, probe, keys))
        .order_by(ProbeResultRow.id)
    )
    if names is not None:
        query = query.where(ProbeResultRow.name.in_(list(names)))
    with engine.connect() as connection:  # Core rows, taken column by column: pandas reads them fast
        columns = list(zip(*connection.execute(query).fetchall()))
    out = pd.DataFrame(dict(zip(RESULT_COLUMNS, columns)) if columns else None, columns=RESULT_COLUMNS)
    return out.astype({"unit": "int64", "step": "int64", "value": "float64"})


def probed(engine: Engine, run_keys: Iterable[str], keys: Iterable[str] | None = None) -> pd.DataFrame:
    """``run, probe, probe_key`` of each finished probe run on these runs (configs ``keys``
    when given) that wrote at least one row: what :func:`probe_frame` reads rows of,
    without reading them."""
    if not has_probe_tables(engine):
        return pd.DataFrame(columns=["run", "probe", "probe_key"])
    wrote = select(ProbeResultRow.id).where(ProbeResultRow.probe_run_id == ProbeRunRow.id).exists()
    query = select(ProbeRunRow.run_key, ProbeRunRow.probe, ProbeRunRow.key).where(
        *_finished(run_keys, None, keys), wrote
    )
    with engine.connect() as connection:
        return pd.DataFrame(
            connection.execute(query.order_by(ProbeRunRow.id)).fetchall(), columns=["run", "probe", "probe_key"]
        )
