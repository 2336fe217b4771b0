"""Calling compiled kernels from Python at the cost of a C call."""


def entry_point(kernel, *args):
    """Call a numba kernel once (compiling or loading it for these argument types), then return its compiled
    entry point for them: calling that skips the dispatcher's type resolution, ~7 µs for a RigParams.

    Only call the entry point with arguments of exactly these types (the driver passes its own buffers)."""
    kernel(*args)
    return kernel.overloads[tuple(kernel.typeof_pyval(a) for a in args)].entry_point
