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
