"""A page of a study's rows from its Parquet table (runner.py writes it, a row group per batch of BATCH_ROWS): in
member order or sorted by one column, reading only the sort column and the row groups that hold the page, so a page
of a 100 000-member study costs one column and a few row groups, not the table.

A sort is stable (equal values keep member order) and puts missing values last in either direction (NaN, then null)."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq


class RowsNotReadable(RuntimeError):
    """The table has no footer yet: the study is still writing it (a Parquet file is readable once closed)."""


class BadSort(ValueError):
    """The sort column is not one of the table's."""


@dataclass(frozen=True)
class RowsPage:
    total: int
    """Rows in the table."""
    columns: list[str]
    """The table's columns, in its order."""
    rows: pa.Table
    """The page: at most `limit` rows from `offset` of the (sorted) table."""


def _open(path: Path) -> pq.ParquetFile:
    try:
        return pq.ParquetFile(path)
    except pa.ArrowInvalid:
        raise RowsNotReadable(f"the rows of study '{path.parent.name}' can be read once it ended (the table is "
                              "written until then)") from None


def check_readable(path: Path) -> None:
    """RowsNotReadable while the study writes the table at path (its footer, read here, comes last)."""
    with _open(path):
        pass


def whole_table(path: Path) -> pa.Table:
    """Every row of the table at path; RowsNotReadable while the study writes it."""
    with _open(path) as table_file:
        return table_file.read()


def read_page(path: Path, offset: int, limit: int, sort: str | None = None, order: str = "asc") -> RowsPage:
    """Rows offset .. offset + limit of the table at path, in member order or by `sort` (order: asc, desc).
    RowsNotReadable while the study writes it; BadSort if sort is not a column."""
    with _open(path) as table_file:
        total, columns = table_file.metadata.num_rows, table_file.schema_arrow.names
        if sort is None:
            positions = np.arange(min(offset, total), min(offset + limit, total))
        elif sort not in columns:
            raise BadSort(f"'{sort}' is not a column of the study's rows (columns: {', '.join(columns)})")
        else:
            keys = table_file.read(columns=[sort])
            direction = "ascending" if order == "asc" else "descending"
            ranked = pc.sort_indices(keys, sort_keys=[(sort, direction, "at_end")]).to_numpy().astype(np.int64)
            positions = ranked[offset:offset + limit]
        group_rows = [table_file.metadata.row_group(i).num_rows for i in range(table_file.num_row_groups)]
        starts = np.concatenate([[0], np.cumsum(group_rows)])
        groups = np.searchsorted(starts, positions, side="right") - 1
        needed = np.unique(groups)
        if not len(needed):
            return RowsPage(total, columns, table_file.schema_arrow.empty_table())
        read = table_file.read_row_groups(needed.tolist())
        read_starts = np.concatenate([[0], np.cumsum([group_rows[g] for g in needed])])  # each group's first, in read
        local = read_starts[np.searchsorted(needed, groups)] + positions - starts[groups]
        return RowsPage(total, columns, read.take(pa.array(local)))
