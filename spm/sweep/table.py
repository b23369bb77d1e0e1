"""The results table of a sweep: one Parquet part per finished sample (``DIR/table/<id>.parquet``,
written to a temporary name and renamed, so a part is whole or absent), read as one table.

A sample is done when its part exists: a stopped sweep started again skips exactly those, and a
sample rerun after a worker died writes the same name, so nothing is counted twice. After every
sweep (and ``spm sweep --report``) the parts are also written as one ``DIR/results.parquet`` and
``DIR/results.csv`` (lists as JSON text), sorted by sample index.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

PARTS = "table"


class ResultTable:
    def __init__(self, sweep_dir: Path):
        self.dir = Path(sweep_dir)
        self.parts = self.dir / PARTS

    def done_ids(self) -> set[str]:
        if not self.parts.is_dir():
            return set()
        return {p.name[: -len(".parquet")] for p in self.parts.glob("*.parquet")}

    def append(self, row: dict[str, Any]) -> Path:
        """Write ``row`` as the part of its sample (replacing an earlier one of the same id)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.parts.mkdir(parents=True, exist_ok=True)
        out = self.parts / f"{row['sample_id']}.parquet"
        tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
        pq.write_table(pa.Table.from_pylist([_cells(row)]), tmp)
        os.replace(tmp, out)
        return out

    def read(self):
        """Every part as one ``pyarrow.Table`` sorted by index (columns unified: a column a part
        lacks is null there, int and float columns become float)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        files = sorted(self.parts.glob("*.parquet")) if self.parts.is_dir() else []
        if not files:
            return pa.table({"sample_id": pa.array([], pa.string()), "index": pa.array([], pa.int64())})
        tables = [pq.read_table(f) for f in files]
        table = pa.concat_tables(tables, promote_options="permissive")
        return table.sort_by("index")

    def rows(self) -> list[dict[str, Any]]:
        return self.read().to_pylist()

    def export(self) -> tuple[Path, Path]:
        """``results.parquet`` and ``results.csv`` from the parts."""
        import pyarrow as pa
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        table = self.read()
        parquet = self.dir / "results.parquet"
        tmp = parquet.with_name(".results.parquet.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, parquet)
        flat = {}
        for name in table.column_names:
            col = table.column(name)
            if pa.types.is_list(col.type) or pa.types.is_large_list(col.type) or pa.types.is_struct(col.type):
                flat[name] = pa.array([None if v is None else json.dumps(v) for v in col.to_pylist()], pa.string())
            elif pa.types.is_null(col.type):
                flat[name] = pa.array([None] * len(col), pa.string())
            else:
                flat[name] = col
        csv = self.dir / "results.csv"
        tmp = csv.with_name(".results.csv.tmp")
        pacsv.write_csv(pa.table(flat), tmp)
        os.replace(tmp, csv)
        return parquet, csv


def _cells(row: dict[str, Any]) -> dict[str, Any]:
    """Plain values Arrow can type: numpy scalars to Python, tuples to lists, NaN kept."""
    out = {}
    for k, v in row.items():
        if hasattr(v, "tolist"):
            v = v.tolist()
        elif isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out
