"""One SQLite database file shared by threads: a connection per live thread, WAL mode, closed together.

A thread's connection is made on its first use and closed once the thread has ended (at the next new
connection, or at `close`), so open files stay bounded by the threads alive, not by every thread that
ever touched the file. The file is made private (mode 0600; SQLite gives its -wal and -shm files the
same mode).
"""

import os
import sqlite3
import threading
from pathlib import Path

from app.store import PRIVATE_FILE_MODE

BUSY_TIMEOUT_S = 10.0
"""How long a writer waits for another thread's or process's transaction, s."""


class SqliteFile:
    """Per-thread connections to the database at `path` (created with its folder if missing)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        os.close(os.open(self.path, os.O_RDWR | os.O_CREAT, PRIVATE_FILE_MODE))
        os.chmod(self.path, PRIVATE_FILE_MODE)
        self._local = threading.local()
        self._connections: dict[threading.Thread, sqlite3.Connection] = {}
        self._lock = threading.Lock()
        self._conn().execute("PRAGMA journal_mode=WAL")

    def _conn(self) -> sqlite3.Connection:
        """This thread's connection (autocommit; foreign keys on; synchronous=NORMAL under WAL)."""
        conn = getattr(self._local, "conn", None)
        if conn is None:
            conn = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False)
            conn.execute("PRAGMA foreign_keys=ON")
            conn.execute("PRAGMA synchronous=NORMAL")
            self._local.conn = conn
            with self._lock:
                for ended in [t for t in self._connections if not t.is_alive()]:
                    self._connections.pop(ended).close()
                self._connections[threading.current_thread()] = conn
        return conn

    @property
    def open_connections(self) -> int:
        """Connections open now (one per live thread that used the file, and any not yet swept)."""
        with self._lock:
            return len(self._connections)

    def close(self) -> None:
        """Close every thread's connection."""
        with self._lock:
            for conn in self._connections.values():
                conn.close()
            self._connections.clear()
        self._local = threading.local()
