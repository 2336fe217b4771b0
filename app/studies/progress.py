"""A study's progress: members done and failed of the total, the rate and the time left, reported after each chunk."""

import time
from dataclasses import dataclass


@dataclass(frozen=True)
class Progress:
    """Where a study stands (what its progress callback receives; the API's `progress` of a running study)."""

    done: int
    """Members finished (with outputs or with an error)."""
    total: int
    failed: int
    """Members finished with an error."""
    members_per_s: float | None
    """Members finished per wall second since the start (None before the first)."""
    eta_s: float | None
    """Wall seconds left at that rate (None before the first member)."""
    elapsed_s: float


def failed_count(rows: list[dict]) -> int:
    """Members of rows that could not run (their `error` is set)."""
    return sum(row["error"] is not None for row in rows)


class ProgressMeter:
    """Counts the rows of the chunks as they end and calls report(Progress) after each (report may be None)."""

    def __init__(self, total: int, report=None) -> None:
        self.total, self.report, self.done, self.failed = total, report, 0, 0
        self._started = time.perf_counter()

    def elapsed_s(self) -> float:
        return time.perf_counter() - self._started

    def add(self, rows: list[dict]) -> None:
        self.done += len(rows)
        self.failed += failed_count(rows)
        if self.report is not None:
            self.report(self.now())

    def now(self) -> Progress:
        elapsed = self.elapsed_s()
        rate = self.done / elapsed if self.done and elapsed > 0 else None
        return Progress(self.done, self.total, self.failed, rate,
                        (self.total - self.done) / rate if rate else None, elapsed)
