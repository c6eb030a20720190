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
"""

from __future__ import annotations

import ctypes
import time

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

CLOCK_ID = time.CLOCK_MONOTONIC


def _clock_gettime_address() -> int:
    if ctypes.sizeof(ctypes.c_long) != 8 or ctypes.sizeof(ctypes.c_void_p) != 8:
        raise ImportError("cabletrack's detector needs a 64-bit platform")
    try:
        function = ctypes.CDLL(None).clock_gettime
    except (AttributeError, OSError, TypeError) as error:
        raise ImportError("cabletrack's detector needs the C library's clock_gettime "
                          "(Linux or macOS)") from error
    return ctypes.cast(function, ctypes.c_void_p).value


#: Address of ``int clock_gettime(clockid_t, struct timespec *)``, for ``monotonic_ns``.
CLOCK_GETTIME = _clock_gettime_address()


@intrinsic
def monotonic_ns(typingctx, address, clock_id):
    """``clock_gettime(clock_id)`` in ns, calling the function at ``address`` (int64).

    Only for compiled code: pass ``CLOCK_GETTIME`` and ``CLOCK_ID``. ``struct
    timespec`` is two 64-bit integers (seconds, nanoseconds) on the 64-bit
    platforms supported.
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
