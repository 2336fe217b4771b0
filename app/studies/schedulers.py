"""Where a study's chunks run: this machine's cores (LocalChunks) or an existing Dask distributed cluster
(DaskChunks). Both call the same chunk function (runner.run_chunk) on the same chunks and yield `(chunk index,
rows)` as chunks end; the runner writes the rows in member order.

On a cluster each chunk is one task with a key of its own; a task whose worker is lost is run again by the scheduler
(distributed's `allowed-failures`, default 3 lost workers per task) and one that raises is retried CHUNK_RETRIES
times. A chunk's rows depend on its members only, so a chunk redone gives the rows it would have given the first
time. `distributed` is the optional extra `hmcl[dask]`, imported only when a scheduler is named.
"""

import time
import uuid
from functools import partial
from multiprocessing import get_context
from urllib.parse import urlsplit

SCHEDULER_TIMEOUT_S = 10.0
"""How long the scheduler has to answer the first connection, s."""
CHUNK_RETRIES = 2
"""Times a chunk that raised on a worker is run again before the study fails."""


class SchedulerError(RuntimeError):
    """The named scheduler cannot be used (a malformed address, no answer, or distributed not installed)."""


def check_address(address: str) -> str:
    """The address if it is `tcp://HOST:PORT` (or tls://), else SchedulerError saying so."""
    parts = urlsplit(address)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in ("tcp", "tls") or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise SchedulerError(f"scheduler '{address}' is not an address of the form tcp://HOST:PORT")
    return address


class LocalChunks:
    """The chunks on this machine: the first in this process, timed; the rest in a spawn pool of `workers` processes
    if they would take pool_worth_s or longer one after another, else here too (runner.POOL_WORTH_S)."""

    def __init__(self, run, study, protocol, chunks: list[list[dict]], workers: int | None, pool_worth_s: float):
        self._run, self._chunks, self._pool = partial(run, study, protocol), chunks, None
        self._workers, self._pool_worth_s = workers, pool_worth_s

    def __iter__(self):
        if not self._chunks:
            return
        started = time.perf_counter()
        yield 0, self._run(self._chunks[0])
        rest = self._chunks[1:]
        serial_s = (time.perf_counter() - started) / len(self._chunks[0]) * sum(map(len, rest))
        workers = min(self._workers or 1, len(rest))
        if workers > 1 and serial_s >= self._pool_worth_s:
            self._pool = get_context("spawn").Pool(workers)
            results = self._pool.imap(self._run, rest)
        else:
            results = map(self._run, rest)
        yield from enumerate(results, start=1)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()


def connect(address: str):
    """A distributed.Client of the scheduler at address; SchedulerError within SCHEDULER_TIMEOUT_S if the address
    is malformed, the scheduler does not answer, or distributed is not installed."""
    check_address(address)
    try:
        from distributed import Client
    except ImportError:
        raise SchedulerError("a Dask scheduler needs the dask extra (pip install 'hmcl[dask]')") from None
    try:
        return Client(address, timeout=SCHEDULER_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError) as error:
        raise SchedulerError(f"the Dask scheduler {address} did not answer within {SCHEDULER_TIMEOUT_S:g} s "
                             f"({error})") from None


class DaskChunks:
    """The chunks as tasks on the Dask cluster at address (module docstring), yielded as they end. Connecting happens
    here (connect), before the runner writes anything."""

    def __init__(self, address: str, run, study, protocol, chunks: list[list[dict]]):
        self._client = connect(address)
        self._run, self._chunks, self._futures = partial(run, study, protocol), chunks, []

    def __iter__(self):
        from distributed import as_completed

        prefix = f"hmcl-chunk-{uuid.uuid4().hex[:12]}"
        self._futures = self._client.map(self._run, self._chunks, key=[f"{prefix}-{i}" for i in range(len(self._chunks))],
                                         retries=CHUNK_RETRIES)
        index = {future.key: i for i, future in enumerate(self._futures)}
        for future in as_completed(self._futures, loop=self._client.loop):
            yield index[future.key], future.result()
            future.release()

    def close(self) -> None:
        if self._futures:
            self._client.cancel(self._futures)
        self._client.close()
