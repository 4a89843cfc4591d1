"""numpy's standard normal float32 draws, compiled: `standard_normal_f32(rng, n)` returns
what `rng.standard_normal(n, dtype=np.float32)` returns, bit for bit, and leaves `rng` where
that call leaves it. A camera frame draws a normal per pixel and channel, and numpy's draw
calls its bit generator through a function pointer per number; here the PCG64 step is
inlined.

numpy's algorithm (random_standard_normal_f: a 256-layer ziggurat fed by 32-bit draws, half
a PCG64 output each): the same tables (numba's copy of numpy's), the same float32 arithmetic
on the fast path and in the tails, and on the wedge test numpy's double precision exp."""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numba.np.random._constants import (
    fi_float,
    ki_float,
    wi_float,
    ziggurat_nor_inv_r_f,
    ziggurat_nor_r_f,
)

MASK_64 = (1 << 64) - 1
#: PCG64's 128-bit LCG multiplier (PCG_DEFAULT_MULTIPLIER_128), high and low halves
MULTIPLIER_HI, MULTIPLIER_LO = 2549297995355413924, 4865540595714422341


@intrinsic
def _mul_hi(typingctx, a, b):
    """The high 64 bits of the 128-bit product of two uint64."""
    sig = types.uint64(types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        wide = ir.IntType(128)
        product = builder.mul(builder.zext(args[0], wide), builder.zext(args[1], wide))
        return builder.trunc(builder.lshr(product, ir.Constant(wide, 64)), ir.IntType(64))
    return sig, codegen


@numba.njit(cache=True, inline="always")
def _next_uint32(state, inc_hi, inc_lo):
    """numpy's pcg64_next32: the buffered upper half of the last output, or a new output
    (the LCG step, then XSL-RR) whose lower half is returned and upper half buffered.
    state: (hi, lo, has_uint32, uinteger)."""
    hi, lo, has_uint32, uinteger = state
    if has_uint32:
        return uinteger, (hi, lo, False, uinteger)
    m_hi, m_lo = np.uint64(MULTIPLIER_HI), np.uint64(MULTIPLIER_LO)
    product_hi = _mul_hi(lo, m_lo) + hi * m_lo + lo * m_hi
    product_lo = lo * m_lo
    lo = product_lo + inc_lo
    hi = product_hi + inc_hi + np.uint64(lo < product_lo)
    folded = hi ^ lo
    rot = hi >> np.uint64(58)
    word = (folded >> rot) | (folded << ((np.uint64(64) - rot) & np.uint64(63)))
    return (np.uint32(word & np.uint64(0xFFFFFFFF)),
            (hi, lo, True, np.uint32(word >> np.uint64(32))))


@numba.njit(cache=True, inline="always")
def _next_float(state, inc_hi, inc_lo):
    r, state = _next_uint32(state, inc_hi, inc_lo)
    return np.float32(np.float32(r >> 8) * np.float32(1.0 / 16777216.0)), state


@numba.njit(cache=True)
def _normals(n, state, inc_hi, inc_lo):
    out = np.empty(n, dtype=np.float32)
    for i in range(n):
        while True:
            r, state = _next_uint32(state, inc_hi, inc_lo)
            idx = r & 0xFF
            rabs = (r >> 9) & 0x0007FFFFF
            x = np.float32(np.float32(rabs) * wi_float[idx])
            if (r >> 8) & 0x1:
                x = -x
            if rabs < ki_float[idx]:
                break
            if idx == 0:
                # the tail beyond the base layer
                while True:
                    u, state = _next_float(state, inc_hi, inc_lo)
                    xx = np.float32(-ziggurat_nor_inv_r_f * np.log1p(np.float32(-u)))
                    u, state = _next_float(state, inc_hi, inc_lo)
                    yy = np.float32(-np.log1p(np.float32(-u)))
                    if np.float32(yy + yy) > np.float32(xx * xx):
                        break
                x = np.float32(ziggurat_nor_r_f + xx)
                if (rabs >> 8) & 0x1:
                    x = -x
                break
            u, state = _next_float(state, inc_hi, inc_lo)
            wedge = np.float32(np.float32((fi_float[idx - 1] - fi_float[idx]) * u)
                               + fi_float[idx])
            if np.float64(wedge) < np.exp(-0.5 * np.float64(x) * np.float64(x)):
                break
        out[i] = x
    return out, state


def standard_normal_f32(rng: np.random.Generator, n: int) -> np.ndarray:
    """rng.standard_normal(n, dtype=np.float32), for a PCG64 generator."""
    bit_generator = rng.bit_generator
    st = bit_generator.state
    if st["bit_generator"] != "PCG64":
        return rng.standard_normal(n, dtype=np.float32)
    s, inc = st["state"]["state"], st["state"]["inc"]
    state = (np.uint64(s >> 64), np.uint64(s & MASK_64), bool(st["has_uint32"]),
             np.uint32(st["uinteger"]))
    out, (hi, lo, has_uint32, uinteger) = _normals(n, state, np.uint64(inc >> 64),
                                                   np.uint64(inc & MASK_64))
    bit_generator.state = {"bit_generator": "PCG64",
                           "state": {"state": int(hi) << 64 | int(lo), "inc": inc},
                           "has_uint32": int(has_uint32), "uinteger": int(uinteger)}
    return out
