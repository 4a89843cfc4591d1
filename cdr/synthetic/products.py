"""Small matrix products in compiled loops, rounded as numpy's `@` rounds them here.

numpy hands float64 products to OpenBLAS, and OpenBLAS's kernels round in their own order:
a matrix times a matrix (dgemm, two or more rows) is a chain of fused multiply-adds from
zero; a matrix of three columns times a vector (dgemv_t, two or more rows), and a vector
times a transposed matrix (the matrix's rows times the vector), are
0 + fma(a2, x2, fma(a0, x0, a1·x1)); a vector times a matrix, a transposed (Fortran-ordered)
matrix times a vector and a vector dot product (one output row) are plain sums from zero.
tests/synthetic checks each against numpy's `@` on random values (zeros and signed zeros
included), so a BLAS that rounds otherwise fails there rather than changing frames.
numba caches each kernel by its own file: after changing these, remove the callers' cached
kernels (cdr/synthetic/__pycache__/*.nbi, *.nbc), which hold their own copies."""

from __future__ import annotations

import numba
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def fma(typingctx, a, b, c):
    """a·b + c rounded once (the FMA instruction, or libm's fma)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)
    return sig, codegen


@intrinsic
def c_fmod(typingctx, a, b):
    """The C library's fmod, called as an external function: unlike np.fmod (LLVM's frem),
    the optimiser does not hoist it out of the branch it is in."""
    sig = types.float64(types.float64, types.float64)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType(), ir.DoubleType()])
        return builder.call(cgutils.get_or_insert_function(builder.module, fnty, "fmod"),
                            args)
    return sig, codegen


@numba.njit(cache=True, inline="always")
def gemm3(a0, a1, a2, b0, b1, b2):
    """An entry of (M, 3) @ (3, N) for M >= 2: row a, column b."""
    return fma(a2, b2, fma(a1, b1, fma(a0, b0, 0.0)))


@numba.njit(cache=True, inline="always")
def gemm4(a0, a1, a2, a3, b0, b1, b2, b3):
    """An entry of (M, 4) @ (4, N) for M >= 2."""
    return fma(a3, b3, fma(a2, b2, fma(a1, b1, fma(a0, b0, 0.0))))


@numba.njit(cache=True, inline="always")
def gemv3(a0, a1, a2, x0, x1, x2):
    """An entry of (M, 3) @ (3,) for M >= 2 (C-ordered rows)."""
    return 0.0 + fma(a2, x2, fma(a0, x0, a1 * x1))


@numba.njit(cache=True, inline="always")
def dot3(a0, a1, a2, b0, b1, b2):
    """(3,) @ (3,), an entry of (3,) @ (3, N) or of a transposed (3, 3) @ (3,)."""
    return ((0.0 + a0 * b0) + a1 * b1) + a2 * b2


@numba.njit(cache=True, inline="always")
def rotated_back(c, s, w0, w1, w2):
    """R^T w for R = geometry.rot_y (cos c, sin s): numpy's (3, 3).T @ (3,)."""
    return (((0.0 + c * w0) + 0.0 * w1) + -s * w2,
            ((0.0 + 0.0 * w0) + 1.0 * w1) + 0.0 * w2,
            ((0.0 + s * w0) + 0.0 * w1) + c * w2)


@numba.njit(cache=True, inline="always")
def times_rot_y(c, s, d0, d1, d2, rows):
    """A row d of numpy's (rows, 3) @ R for R = geometry.rot_y (cos c, sin s)."""
    if rows >= 2:
        return (gemm3(d0, d1, d2, c, 0.0, -s), gemm3(d0, d1, d2, 0.0, 1.0, 0.0),
                gemm3(d0, d1, d2, s, 0.0, c))
    return (dot3(d0, d1, d2, c, 0.0, -s), dot3(d0, d1, d2, 0.0, 1.0, 0.0),
            dot3(d0, d1, d2, s, 0.0, c))


@numba.njit(cache=True, inline="always")
def row_dot(a0, a1, a2, x0, x1, x2, rows):
    """A row of numpy's (rows, 3) @ (3,)."""
    return gemv3(a0, a1, a2, x0, x1, x2) if rows >= 2 else dot3(a0, a1, a2, x0, x1, x2)
