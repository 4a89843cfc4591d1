"""numpy's normal draws, compiled: `standard_normal_f32(rng, n)` returns what
`rng.standard_normal(n, dtype=np.float32)` returns and `normal(rng, loc, scale, n)` what
`rng.normal(loc, scale, n)` returns, bit for bit, and leave `rng` where those calls leave it.
A camera frame draws a normal per pixel and channel, and numpy's draw calls its bit generator
through a function pointer per number; here the PCG64 step is inlined.

numpy's algorithms (random_standard_normal_f and random_standard_normal: 256-layer ziggurats
fed by 32-bit draws, half a PCG64 output each, or by whole 64-bit outputs): the same tables
(numba's copy of numpy's), the same float32 or float64 arithmetic on the fast path and in the
tails, and on the float32 wedge test numpy's double precision exp."""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numba.np.random._constants import (
    fi_double,
    fi_float,
    ki_double,
    ki_float,
    wi_double,
    wi_float,
    ziggurat_nor_inv_r,
    ziggurat_nor_inv_r_f,
    ziggurat_nor_r,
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
def _next_uint64(state, inc_hi, inc_lo):
    """numpy's pcg64_next64: the LCG step, then XSL-RR, of state (hi, lo, has_uint32,
    uinteger); the buffered half word stays as it is."""
    hi, lo, has_uint32, uinteger = state
    m_hi, m_lo = np.uint64(MULTIPLIER_HI), np.uint64(MULTIPLIER_LO)
    product_hi = _mul_hi(lo, m_lo) + hi * m_lo + lo * m_hi
    product_lo = lo * m_lo
    lo = product_lo + inc_lo
    hi = product_hi + inc_hi + np.uint64(lo < product_lo)
    folded = hi ^ lo
    rot = hi >> np.uint64(58)
    word = (folded >> rot) | (folded << ((np.uint64(64) - rot) & np.uint64(63)))
    return word, (hi, lo, has_uint32, uinteger)


@numba.njit(cache=True, inline="always")
def _next_uint32(state, inc_hi, inc_lo):
    """numpy's pcg64_next32: the buffered upper half of the last output, or a new output
    whose lower half is returned and upper half buffered."""
    if state[2]:
        return state[3], (state[0], state[1], False, state[3])
    word, (hi, lo, _, _) = _next_uint64(state, inc_hi, inc_lo)
    return (np.uint32(word & np.uint64(0xFFFFFFFF)),
            (hi, lo, True, np.uint32(word >> np.uint64(32))))


@numba.njit(cache=True, inline="always")
def _next_double(state, inc_hi, inc_lo):
    word, state = _next_uint64(state, inc_hi, inc_lo)
    return np.float64(word >> np.uint64(11)) * (1.0 / 9007199254740992.0), state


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


@numba.njit(cache=True)
def _normals_f64(n, loc, scale, state, inc_hi, inc_lo):
    """numpy's random_normal: loc + scale · random_standard_normal."""
    out = np.empty(n)
    for i in range(n):
        while True:
            r, state = _next_uint64(state, inc_hi, inc_lo)
            idx = r & np.uint64(0xFF)
            r >>= np.uint64(8)
            rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
            x = np.float64(rabs) * wi_double[idx]
            if r & np.uint64(0x1):
                x = -x
            if rabs < ki_double[idx]:
                break
            if idx == 0:
                # the tail beyond the base layer
                while True:
                    u, state = _next_double(state, inc_hi, inc_lo)
                    xx = -ziggurat_nor_inv_r * np.log1p(-u)
                    u, state = _next_double(state, inc_hi, inc_lo)
                    yy = -np.log1p(-u)
                    if yy + yy > xx * xx:
                        break
                x = ziggurat_nor_r + xx
                if (rabs >> np.uint64(8)) & np.uint64(0x1):
                    x = -x
                break
            u, state = _next_double(state, inc_hi, inc_lo)
            if (fi_double[idx - 1] - fi_double[idx]) * u + fi_double[idx] < np.exp(-0.5 * x * x):
                break
        out[i] = loc + scale * x
    return out, state


def _drawn(rng: np.random.Generator, draw, *args):
    """Run a compiled draw on the PCG64 state of `rng` and leave `rng` where it ends."""
    bit_generator = rng.bit_generator
    st = bit_generator.state
    s, inc = st["state"]["state"], st["state"]["inc"]
    state = (np.uint64(s >> 64), np.uint64(s & MASK_64), bool(st["has_uint32"]),
             np.uint32(st["uinteger"]))
    out, (hi, lo, has_uint32, uinteger) = draw(*args, state, np.uint64(inc >> 64),
                                               np.uint64(inc & MASK_64))
    bit_generator.state = {"bit_generator": "PCG64",
                           "state": {"state": int(hi) << 64 | int(lo), "inc": inc},
                           "has_uint32": int(has_uint32), "uinteger": int(uinteger)}
    return out


def standard_normal_f32(rng: np.random.Generator, n: int) -> np.ndarray:
    """rng.standard_normal(n, dtype=np.float32)."""
    if rng.bit_generator.state["bit_generator"] != "PCG64":
        return rng.standard_normal(n, dtype=np.float32)
    return _drawn(rng, _normals, n)


def normal(rng: np.random.Generator, loc: float, scale: float, n: int) -> np.ndarray:
    """rng.normal(loc, scale, n)."""
    if rng.bit_generator.state["bit_generator"] != "PCG64":
        return rng.normal(loc, scale, n)
    return _drawn(rng, _normals_f64, n, float(loc), float(scale))
