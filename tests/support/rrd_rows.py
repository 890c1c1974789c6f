"""Reading back a rerun ``.rrd`` file in tests: every logged row, by entity path, in logging order."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import pyarrow as pa
from rerun.chunk import RrdReader

ROW_ID = "rerun.controls.RowId"


def rrd_rows(path: Path | str) -> dict[str, list[dict[str, Any]]]:
    """Entity path -> its rows, oldest first (by row id, which grows with logging time); each
    row maps a column (``"Boxes3D:centers"``, the timelines ``"iteration"``, ``"stamp"``...) to
    its Python value (timestamps as integer nanoseconds), None where that row left it unset."""
    rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        columns = {}
        for name in batch.schema.names:
            column = batch.column(name)
            columns[name] = (column.cast(pa.int64()) if pa.types.is_timestamp(column.type) else column).to_pylist()
        for index in range(batch.num_rows):
            rows[chunk.entity_path].append({name: values[index] for name, values in columns.items()})
    return {path: sorted(entity, key=lambda row: row[ROW_ID]) for path, entity in rows.items()}


def latest(rows: dict[str, list[dict[str, Any]]], entity: str, column: str) -> Any:
    """The newest value of ``column`` logged on ``entity`` (KeyError when it never was)."""
    for row in reversed(rows.get(entity, [])):
        if row.get(column) is not None:
            return row[column]
    raise KeyError(f"{column} was never logged on {entity}; logged there: "
                   f"{sorted({name for row in rows.get(entity, []) for name, value in row.items() if value is not None})}")
