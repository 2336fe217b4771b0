"""A whole hour of recording downloaded as CSV through the Runs page, with the server's peak memory (issue 16).

The store's own Recorder writes `--minutes` (default 60) of the engine's 40-signal telemetry at 2 kHz
(tests/long_recording.py), a server without an engine serves it on 127.0.0.1, and Debian's headless Chromium
signs in, opens the run on the Runs page and clicks "Download CSV" (the browser's own download, authorised by
the download cookie, streamed by the server). Prints the rows, the file size, the time from the click to the
whole file on disk, the throughput and the server process's peak RSS growth over the download.

    python3 benchmarks/download_memory.py [--minutes 60]
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from long_recording import count_data_rows, download_through_page, serve_long_run  # noqa: E402
from web_support import chromium  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="length of the recording, min")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(dir=Path(__file__).resolve().parent.parent) as data_dir:
        start = time.monotonic()
        with serve_long_run(Path(data_dir), args.minutes * 60) as (live, token, run_id, rows):
            print(f"recording: {args.minutes:g} min, {rows} rows, written in {time.monotonic() - start:.1f} s")
            with chromium({"width": 1280, "height": 900}) as browser:
                got = download_through_page(browser, live, token, run_id, timeout_ms=1_800_000)
                size_mb = got.path.stat().st_size / 1e6
                counted = count_data_rows(got.path)
        print(f"download: {got.suggested_filename}, failure {got.failure}, {size_mb:.0f} MB, {counted} data rows "
              f"({'all' if counted == rows else 'NOT all'} of the {rows} recorded)")
        print(f"time from the click to the whole file: {got.seconds:.1f} s ({size_mb / got.seconds:.0f} MB/s)")
        print(f"server peak RSS growth over the download: {got.rss_growth_mb:.1f} MB")


if __name__ == "__main__":
    main()
