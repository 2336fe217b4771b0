"""Small compiled helpers the kernels share, and calling a kernel from Python at the cost of a C call."""

from numba import njit


@njit(cache=True)
def copy_into(dst, offset, src):
    """dst[offset:offset + len(src)] = src, as a loop: numba's slice assignment of one array to another compiles
    its broadcasting and shape-error machinery (about 2 s of a cold start) for what is a copy of known length."""
    for i in range(src.shape[0]):
        dst[offset + i] = src[i]


@njit(cache=True)
def any_positive(values):
    """Whether any value is > 0 (NaN is not), one compiled pass: on a column of a chunk's row-major rows, Python's
    max over its list took 0.1 ms a 2048-row chunk (a float object per row)."""
    for i in range(values.shape[0]):
        if values[i] > 0.0:
            return True
    return False


def entry_point(kernel, *args):
    """Call a numba kernel once (compiling or loading it for these argument types), then return its compiled
    entry point for them: calling that skips the dispatcher's type resolution, ~7 µs for a RigParams.

    Only call the entry point with arguments of exactly these types (the driver passes its own buffers)."""
    kernel(*args)
    return kernel.overloads[tuple(kernel.typeof_pyval(a) for a in args)].entry_point
