"""The ledger's rows as files: rows.parquet and rows.csv (one line per run, the columns of
hil.sweeps.rows.flat_row), written with pyarrow from the same table so the two always agree."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from hil.sweeps.rows import flat_row


def table(rows: list[dict[str, Any]], axes: list[str], metrics: list[str]) -> pa.Table:
    flat = [flat_row(r, axes, metrics) for r in rows]
    if not flat:
        return pa.table({c: pa.array([], pa.string()) for c in ("run", "status", "message")})
    return pa.Table.from_pylist(flat)


def export(
    rows: list[dict[str, Any]], axes: list[str], metrics: list[str], folder: Path
) -> tuple[Path, Path]:
    """Write rows.parquet and rows.csv into folder; their paths."""
    t = table(rows, axes, metrics)
    pq_path, csv_path = Path(folder) / "rows.parquet", Path(folder) / "rows.csv"
    pq.write_table(t, pq_path)
    pacsv.write_csv(t, csv_path)
    return pq_path, csv_path
