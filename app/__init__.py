"""hmcl: experiment dashboard for a hybrid mock circulatory loop (H-MCL)."""

import hashlib
import os
from pathlib import Path

__version__ = "0.1.0"


def _numba_cache_dir() -> str:
    """A numba cache folder keyed by the source of the numeric core.

    numba's on-disk cache checks only the time stamp of the file that holds a jitted function, not
    of the kernels it calls from other modules: after an edit or an upgrade a cached caller would run
    the old callee. Keying the folder on a hash of every kernel source makes any change start afresh.
    """
    digest = hashlib.sha1(__version__.encode())
    for source in sorted((Path(__file__).parent / "engine").rglob("*.py")):
        digest.update(source.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "hmcl" / "numba"
    return str(base / digest.hexdigest()[:16])


os.environ.setdefault("NUMBA_CACHE_DIR", _numba_cache_dir())
# One BLAS thread: every matrix hmcl hands to BLAS is at most 4 x 4 (reference-filter design), and OpenBLAS's
# worker threads spin on the other core after each call. Measured with benchmarks/closed_loop_speed.py: the
# process's CPU time was twice its wall time (100x against 198x real time); with one thread both read 210x.
# Takes effect where hmcl is imported before numpy: the server, the engine and pre-flight processes, the CLI.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
