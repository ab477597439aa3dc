"""A monotonic clock callable from numba kernels (and cacheable on disk).

A signal cannot interrupt a running numba kernel, so time budgets are enforced inside
the kernels. ctypes function pointers would block numba's on-disk cache ("dynamic
globals"), so the call to clock_gettime is emitted as an LLVM intrinsic instead and
the symbol is resolved from the running process's libc.
"""

import ctypes
import time

import llvmlite.binding as llvm
import numba
from llvmlite import ir
from numba import njit, types
from numba.core.extending import intrinsic

CLOCK_MONOTONIC = 1  # Linux value; matches time.monotonic()

llvm.add_symbol(
    "clock_gettime", ctypes.cast(ctypes.CDLL(None).clock_gettime, ctypes.c_void_p).value
)


@intrinsic
def _clock_gettime_monotonic(typingctx):
    sig = types.float64()

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        i32 = ir.IntType(32)
        f64 = ir.DoubleType()
        timespec = ir.ArrayType(i64, 2)
        fnty = ir.FunctionType(i32, [i32, timespec.as_pointer()])
        fn = builder.module.globals.get("clock_gettime")
        if fn is None:
            fn = ir.Function(builder.module, fnty, "clock_gettime")
        ts = builder.alloca(timespec)
        builder.call(fn, [ir.Constant(i32, CLOCK_MONOTONIC), ts])
        zero = ir.Constant(i32, 0)
        sec = builder.load(builder.gep(ts, [zero, zero]))
        nsec = builder.load(builder.gep(ts, [zero, ir.Constant(i32, 1)]))
        return builder.fadd(
            builder.sitofp(sec, f64),
            builder.fmul(builder.sitofp(nsec, f64), ir.Constant(f64, 1e-9)),
        )

    return sig, codegen


@njit(cache=True, nogil=True)
def monotonic():
    """Seconds on the same clock as time.monotonic(), from inside a kernel."""
    return _clock_gettime_monotonic()


if numba.config.DISABLE_JIT:  # intrinsics do not run as Python (debugging the kernels)
    monotonic = time.monotonic  # noqa: F811


def deadline_after(seconds):
    """Absolute deadline for a kernel budget; inf when seconds is None or inf."""
    if seconds is None or seconds == float("inf"):
        return float("inf")
    return time.monotonic() + float(seconds)
