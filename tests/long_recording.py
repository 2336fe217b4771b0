"""A long recording made fast: the engine's own telemetry schema, written by the store's own Recorder.

`write_long_recording(directory, duration_s)` records `duration_s` of 2 kHz rows in the schema the engine records
(`telemetry_signals(PROGRAM_SIGNALS)`, 40 signals; exec_s and late_s in single precision, as RunManager records
them). The rows come from `SyntheticTelemetry`, a stand-in for the engine's ring buffer that holds every row at
once and makes each batch the Recorder reads on demand, so an hour takes seconds rather than an hour: time at
DT_S, pressures (Pa) 80 ± 40 mmHg gauge in a 1.5 Hz wave, every other signal 1 ± 0.5 in the same wave but for
the flags of the program (new_beat, segment_index, in_analysis), which stay 0. Also what a download of it is
checked with: its CSV's data rows, and this process's peak resident memory (Linux /proc). `serve_long_run` is a
server without an engine (an export needs none) holding one such run; `download_through_page` is what a person
does: open the run on the Runs page and click "Download CSV", the browser downloading the link itself.
"""

import time
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import numpy as np

from api_support import PROTOCOLS_DIR, LiveServer
from app.api.context import AppContext
from app.engine.execution.program import PROGRAM_SIGNALS
from app.engine.execution.step import telemetry_signals
from app.runtime.manager import RECORDING_FLOAT32
from app.store.recording import Recorder
from app.units import P_ATM_PA, PA_PER_MMHG
from web_support import TIMEOUT_MS, signed_in

DT_S = 0.5e-3
"""Sample period, s (the engine's 2 kHz)."""
FLAGS = ("new_beat", "segment_index", "in_analysis")


class SyntheticTelemetry:
    """What Recorder reads of a TelemetryBuffer (signals, names, count, column, read_since), `rows` rows long."""

    def __init__(self, rows: int) -> None:
        self.signals = telemetry_signals(PROGRAM_SIGNALS)
        self.names = [name for name, _ in self.signals]
        self.count = rows
        pressure = np.array([unit == "Pa" for _, unit in self.signals])
        flag = np.array([name in FLAGS for name in self.names])
        self._base = np.where(pressure, P_ATM_PA + 80.0 * PA_PER_MMHG, np.where(flag, 0.0, 1.0))
        self._swing = np.where(pressure, 40.0 * PA_PER_MMHG, np.where(flag, 0.0, 0.5))
        self._time = self.names.index("t_s")

    def column(self, name: str) -> int:
        return self.names.index(name)

    def read_since(self, seq: int, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        end = self.count if max_rows is None else min(self.count, seq + max_rows)
        t = np.arange(seq, end) * DT_S
        rows = self._base + self._swing * np.sin(2 * np.pi * 1.5 * t)[:, None]
        rows[:, self._time] = t
        return rows, end, 0


def write_long_recording(directory: Path, duration_s: float) -> int:
    """Record duration_s of synthetic engine telemetry into directory; the rows written."""
    source = SyntheticTelemetry(round(duration_s / DT_S))
    recorder = Recorder(source, directory, sample_period_s=DT_S, float32_signals=RECORDING_FLOAT32, fsync=False,
                        start_seq=0, metadata={"synthetic": True})
    recorder.start()
    recorder.stop(timeout=None)
    return recorder.rows_written


def peak_rss_reset() -> None:
    """Reset this process's peak resident set size (VmHWM) to its current size (Linux: clear_refs 5)."""
    Path("/proc/self/clear_refs").write_text("5")


def status_mb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) / 1024
    raise KeyError(field)


def count_data_rows(path: Path) -> int:
    """Lines of a CSV export that are neither comments nor its header."""
    lines = comments = 0
    with path.open("rb") as file:
        for block in iter(lambda: file.read(1 << 24), b""):
            lines += block.count(b"\n")
    with path.open("rb") as file:
        for line in file:
            if not line.startswith(b"#"):
                break
            comments += 1
    return lines - comments - 1


@contextmanager
def serve_long_run(data_dir: Path, duration_s: float):
    """(LiveServer, viewer token, run id, rows recorded) of a stopped run of duration_s synthetic telemetry."""
    context = AppContext.open(data_dir, protocols_dir=PROTOCOLS_DIR)
    try:
        token = context.api.create_token("viewer", label="long download")[0]
        run_id = context.runs.create_run(protocol_name="long", protocol_revision="1", protocol_text="long",
                                         settings={"dt_s": DT_S}, rig_design="atraumatic", driver="sim",
                                         operator="test")
        context.runs.set_state(run_id, "running", source="test", t_s=0.0)
        rows = write_long_recording(context.recording_dir(run_id), duration_s)
        context.runs.set_state(run_id, "stopping", source="test", t_s=duration_s)
        context.runs.set_state(run_id, "stopped", source="test", t_s=duration_s)
        with LiveServer(context) as live:
            yield live, token, run_id, rows
    finally:
        context.close()


class Downloaded(NamedTuple):
    path: Path
    suggested_filename: str
    failure: str | None
    href: str
    seconds: float
    """From the click to the whole file on disk."""
    rss_growth_mb: float
    """This (the server's) process's peak RSS over the download less its RSS before."""


def download_through_page(browser, live, token: str, run_id: str, timeout_ms: float) -> Downloaded:
    """Sign in as token, open run_id on the Runs page, wait for its plots, click "Download CSV" and wait for the
    browser's download to finish, measuring this process's peak RSS over it."""
    page = signed_in(browser, live.url, token, "viewer")
    page.click("#pages button[data-page=runs]")
    page.click(f"#rn-list button.rn-open[data-id='{run_id}']", timeout=TIMEOUT_MS)
    page.wait_for_selector("#rn-plots .chart .u-over", timeout=timeout_ms)  # the plots' own reads are done
    link = page.locator("#rn-downloads a[data-format=csv]")
    peak_rss_reset()
    before_mb, start = status_mb("VmRSS"), time.monotonic()
    with page.expect_download(timeout=timeout_ms) as download:
        link.click()
    path = Path(download.value.path())  # waits for the whole file
    return Downloaded(path, download.value.suggested_filename, download.value.failure(), link.get_attribute("href"),
                      time.monotonic() - start, status_mb("VmHWM") - before_mb)
