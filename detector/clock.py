"""A monotonic clock that compiled kernels can read, for stage timings inside one kernel.

``Detector.detect`` runs a frame's stages (threshold, features, Hough) in one
compiled call, because returning to Python between them costs more than a
tenth of a ``row_step=10`` frame. The stage times in ``Detection.timings_ms``
are then read inside the kernel from the C library's ``clock_gettime``, the
clock behind ``time.monotonic``.

numba cannot cache a function that calls a ctypes function it sees as a global,
and passing the ctypes object itself costs microseconds per call. So the
kernel takes the function's address as a plain integer, ``CLOCK_GETTIME``, and
calls it through ``monotonic_ns``.

Where the C library has no ``clock_gettime`` (Windows), or its ``struct timespec``
is not two 64-bit integers, ``CLOCK_GETTIME`` is instead the address of a ctypes
callback with the same signature that reads ``time.perf_counter_ns``: the kernel
is the same, so it compiles and caches alike, and each read costs a few us (it
takes the GIL) instead of about 20 ns. ``CLOCK_SOURCE`` says which one is used.
"""

from __future__ import annotations

import ctypes
import time

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

#: ``int clock_gettime(clockid_t, struct timespec *)``, the timespec as ``monotonic_ns`` reads it.
_CLOCK_FUNCTION = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_int64))


@_CLOCK_FUNCTION
def _perf_counter_clock(clock_id, timespec):
    """``clock_gettime``'s signature over ``time.perf_counter_ns`` (``clock_id`` is ignored)."""
    timespec[0], timespec[1] = divmod(time.perf_counter_ns(), 1_000_000_000)
    return 0


def _clock() -> tuple[int, int, str]:
    """``(address, clock_id, source)`` of the clock ``monotonic_ns`` calls."""
    clock_id = getattr(time, "CLOCK_MONOTONIC", None)
    try:
        function = ctypes.CDLL(None).clock_gettime
    except (AttributeError, OSError, TypeError):  # TypeError: Windows loads no CDLL(None)
        function = None
    # timespec is (time_t, long): two 64-bit integers where long is (LP64: Linux, macOS).
    if function is None or clock_id is None or ctypes.sizeof(ctypes.c_long) != 8:
        function, clock_id, source = _perf_counter_clock, 0, "time.perf_counter_ns"
    else:
        source = "clock_gettime"
    return ctypes.cast(function, ctypes.c_void_p).value, clock_id, source


#: Address of ``int clock_gettime(clockid_t, struct timespec *)`` (or of the fallback with
#: its signature), the clock to pass it, and which of the two it is.
CLOCK_GETTIME, CLOCK_ID, CLOCK_SOURCE = _clock()


@intrinsic
def monotonic_ns(typingctx, address, clock_id):
    """``clock_gettime(clock_id)`` in ns, calling the function at ``address`` (int64).

    Only for compiled code: pass ``CLOCK_GETTIME`` and ``CLOCK_ID``. ``struct
    timespec`` is read as two 64-bit integers (seconds, nanoseconds): the C
    library's where ``CLOCK_SOURCE`` is ``"clock_gettime"``, else the fallback's.
    """
    if not (isinstance(address, types.Integer) and isinstance(clock_id, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        int32, int64 = ir.IntType(32), ir.IntType(64)
        timespec = cgutils.alloca_once(builder, ir.ArrayType(int64, 2))
        function_type = ir.FunctionType(int32, [int32, timespec.type])
        function = builder.inttoptr(args[0], function_type.as_pointer())
        builder.call(function, [builder.trunc(args[1], int32), timespec])
        zero = ir.Constant(int32, 0)
        seconds = builder.load(builder.gep(timespec, [zero, zero]))
        nanoseconds = builder.load(builder.gep(timespec, [zero, ir.Constant(int32, 1)]))
        return builder.add(builder.mul(seconds, ir.Constant(int64, 1_000_000_000)), nanoseconds)

    return types.int64(address, clock_id), codegen
