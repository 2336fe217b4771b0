"""A page of a study's rows (app/studies/rows.py) against the whole table sorted in Python: member order or sorted
by a column either way, stable, NaN then null last, across the row groups the runner writes; a file still being
written is RowsNotReadable, an unknown column BadSort."""

import math

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from app.studies.rows import BadSort, RowsNotReadable, read_page

GROUP_ROWS = 7  # row groups of 7 rows: a page crosses several


def _table(path, n=100):
    """n rows in row groups of GROUP_ROWS: `flow` repeats values (ties), has NaN and null; `state` is text."""
    rows = [{"member": i, "flow": None if i % 17 == 3 else math.nan if i % 13 == 5 else float((i * 37) % 11),
             "state": None if i % 9 == 0 else f"s{(i * 7) % 5}"} for i in range(n)]
    schema = pa.schema([("member", pa.int64()), ("flow", pa.float64()), ("state", pa.string())])
    with pq.ParquetWriter(path, schema) as writer:
        for start in range(0, n, GROUP_ROWS):
            writer.write_table(pa.Table.from_pylist(rows[start:start + GROUP_ROWS], schema=writer.schema))
    return rows


def _expected(rows, column, descending):
    """Python's stable sort of the rows by column, then NaN, then null (each in member order) whichever the
    direction."""
    def nan(v):
        return isinstance(v, float) and math.isnan(v)
    present = [r for r in rows if r[column] is not None and not nan(r[column])]
    return (sorted(present, key=lambda r: r[column], reverse=descending) + [r for r in rows if nan(r[column])]
            + [r for r in rows if r[column] is None])


def _members(page):
    return page.rows.column("member").to_pylist()


def test_pages_in_member_order_cross_row_groups_and_stop_at_the_end(tmp_path):
    path = tmp_path / "members.parquet"
    _table(path)
    assert pq.ParquetFile(path).num_row_groups == 15
    page = read_page(path, 5, 20)
    assert page.total == 100 and page.columns == ["member", "flow", "state"] and _members(page) == list(range(5, 25))
    assert _members(read_page(path, 95, 20)) == list(range(95, 100))
    assert read_page(path, 100, 20).rows.num_rows == 0


@pytest.mark.parametrize("column", ["flow", "state", "member"])
@pytest.mark.parametrize("order", ["asc", "desc"])
def test_a_sorted_page_is_that_slice_of_the_whole_table_sorted_stably_missing_last(tmp_path, column, order):
    path = tmp_path / "members.parquet"
    rows = _table(path)
    expected = [r["member"] for r in _expected(rows, column, order == "desc")]
    pages = [_members(read_page(path, offset, 12, column, order)) for offset in range(0, 100, 12)]
    assert [m for page in pages for m in page] == expected
    assert _members(read_page(path, 30, 12, column, order)) == expected[30:42]


def test_a_file_being_written_and_an_unknown_column_are_their_errors(tmp_path):
    path = tmp_path / "members.parquet"
    writer = pq.ParquetWriter(path, pa.schema([("member", pa.int64())]))
    writer.write_table(pa.table({"member": [0, 1]}))
    with pytest.raises(RowsNotReadable, match="can be read once it ended"):
        read_page(path, 0, 10)
    writer.close()
    assert _members(read_page(path, 0, 10)) == [0, 1]
    with pytest.raises(BadSort, match="'flow' is not a column of the study's rows \\(columns: member\\)"):
        read_page(path, 0, 10, "flow")
