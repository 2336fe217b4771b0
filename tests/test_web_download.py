"""A long recording's CSV downloaded through the Runs page by the browser itself, streamed by the server.

A server without an engine holds one run whose recording the store's own Recorder wrote: DURATION_S of the
engine's 40-signal telemetry at 2 kHz (tests/long_recording.py). Chromium signs in, opens the run on the Runs
page and clicks "Download CSV": the page sets the download cookie and the browser downloads the link itself (no
Blob). The file's data rows are counted (one per recorded row) and the growth of the server process's peak
resident memory over the download (VmHWM after resetting it through /proc/self/clear_refs; the server is this
process, Chromium another) must stay within RSS_BUDGET_MB. DURATION_S is 10 min, the longest that keeps this test
near 30 s here (an 824 MB file); benchmarks/download_memory.py downloads a whole hour (4.9 GB) the same way and
prints its figures.
"""

import pytest

from long_recording import count_data_rows, download_through_page, serve_long_run
from web_support import chromium

DURATION_S = 600.0
RSS_BUDGET_MB = 64
"""Peak RSS growth allowed over the download: app/store/export.py holds one block (BLOCK_ROWS rows, 5 MB at 40
signals), one CSV_ROWS text block (1.6 MB) and pieces of STREAM_BYTES; the rest is room for the allocator."""
DOWNLOAD_TIMEOUT_MS = 180_000


@pytest.fixture(scope="module")
def long_run(tmp_path_factory):
    with serve_long_run(tmp_path_factory.mktemp("long-download"), DURATION_S) as served:
        yield served


def test_a_long_recording_downloads_as_csv_through_the_page_within_the_memory_budget(long_run):
    live, token, run_id, rows = long_run
    assert rows == round(DURATION_S / 0.5e-3)
    with chromium({"width": 1280, "height": 900}) as browser:
        got = download_through_page(browser, live, token, run_id, DOWNLOAD_TIMEOUT_MS)
        size_mb = got.path.stat().st_size / 1e6  # the browser's file lives as long as its context
        counted = count_data_rows(got.path)
    assert got.href == f"/api/v1/runs/{run_id}/data?format=csv"  # a plain link: no token in the URL
    assert got.failure is None and got.suggested_filename == f"{run_id}.csv"
    assert counted == rows, f"{size_mb:.0f} MB"
    print(f"{DURATION_S:g} s recording, {rows} rows, {size_mb:.0f} MB of CSV in {got.seconds:.1f} s; "
          f"server peak RSS growth {got.rss_growth_mb:.1f} MB (budget {RSS_BUDGET_MB} MB)")
    assert got.rss_growth_mb < RSS_BUDGET_MB
