"""The latched fault on disk: it survives a restart, and writing it needs no free space.

`FaultLatch` keeps the fault an operator has not yet acknowledged in one file of FAULT_FILE_BYTES,
allocated when the data directory is first opened and then only overwritten in place (pwrite and
fsync over blocks it already owns), so a full disk, the very fault it may have to record, cannot
stop it. The text is JSON padded with spaces; an empty object means nothing is latched. A cause too
long for the file is cut.
"""

import json
import os
from pathlib import Path

from app.store import PRIVATE_FILE_MODE

FAULT_FILE = "latched-fault.json"
FAULT_FILE_BYTES = 4096
"""Size of the latch file, bytes (a cause and its run id fit many times over)."""


class FaultLatch:
    """The latch file of a data directory (module docstring)."""

    def __init__(self, data_dir: str | os.PathLike) -> None:
        self.path = Path(data_dir) / FAULT_FILE
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, PRIVATE_FILE_MODE)
        try:
            if os.fstat(fd).st_size < FAULT_FILE_BYTES:
                os.posix_fallocate(fd, 0, FAULT_FILE_BYTES)
                os.pwrite(fd, self._encode(None), 0)
                os.fsync(fd)
        finally:
            os.close(fd)

    @staticmethod
    def _encode(fault: dict | None) -> bytes:
        fault = dict(fault or {})
        text = json.dumps(fault).encode()
        if len(text) > FAULT_FILE_BYTES and "cause" in fault:
            excess = len(text) - FAULT_FILE_BYTES + 8
            fault["cause"] = fault["cause"][:max(0, len(fault["cause"]) - excess)] + "…"
            text = json.dumps(fault).encode()
        return text.ljust(FAULT_FILE_BYTES)

    def load(self) -> dict | None:
        """The latched fault ({run_id, t_s, cause, signal}), or None."""
        try:
            fault = json.loads(self.path.read_bytes().decode("utf-8", "replace") or "{}")
        except (OSError, ValueError):
            return None
        return fault if isinstance(fault, dict) and fault.get("cause") else None

    def store(self, fault: dict | None) -> None:
        """Latch `fault` (None: clear the latch); OSError only if the file itself cannot be written."""
        fd = os.open(self.path, os.O_WRONLY)
        try:
            os.pwrite(fd, self._encode(fault), 0)
            os.fsync(fd)
        finally:
            os.close(fd)
