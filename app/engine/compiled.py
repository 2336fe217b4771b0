"""Small compiled helpers the kernels share, and calling a kernel from Python at the cost of a C call."""

from numba import njit


@njit(cache=True)
def copy_into(dst, offset, src):
    """dst[offset:offset + len(src)] = src, as a loop: numba's slice assignment of one array to another compiles
    its broadcasting and shape-error machinery (about 2 s of a cold start) for what is a copy of known length."""
    for i in range(src.shape[0]):
        dst[offset + i] = src[i]


def entry_point(kernel, *args):
    """Call a numba kernel once (compiling or loading it for these argument types), then return its compiled
    entry point for them: calling that skips the dispatcher's type resolution, ~7 µs for a RigParams.

    Only call the entry point with arguments of exactly these types (the driver passes its own buffers)."""
    kernel(*args)
    return kernel.overloads[tuple(kernel.typeof_pyval(a) for a in args)].entry_point
