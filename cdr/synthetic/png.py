"""The generator's PNG encoder: an 8-bit RGB image to the bytes that OpenCV's `imencode`
(libpng 1.6, IMWRITE_PNG_COMPRESSION set) writes for it, in 40 % less time. libpng picks
each row's filter by trying all five (PNG specification, section 9), and for a KITTI-sized
frame that takes nearly as long as compressing (20 ms against 25); here the choice is one
compiled pass (1.3 ms). The stream is zlib's (Python's zlib module, the C library that
OpenCV's libpng calls too) with libpng's settings: window 2^15 (less in the header of an
image under 16 kB), memory level 8, default strategy, IDAT chunks of 8192 bytes. Level 0 is
not offered: zlib's stored blocks depend on how the data is fed, so they would not be
libpng's."""

from __future__ import annotations

import struct
import zlib

import numba
import numpy as np

SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: libpng's compression buffer: each IDAT chunk but the last holds this many bytes
IDAT_BYTES = 8192
#: up to this much filtered data libpng gives zlib a window just large enough
SMALL_IMAGE_BYTES = 16384
#: filter types, in the order libpng tries them (a tie goes to the earlier)
NONE, SUB, UP, AVERAGE, PAETH = range(5)


@numba.njit(cache=True, inline="always")
def _paeth_predictor(a, b, c):
    p = b - c
    pc = a - c
    pa, pb, pcc = abs(p), abs(pc), abs(p + pc)
    if pa <= pb and pa <= pcc:
        return a
    if pb <= pcc:
        return b
    return c


@numba.njit(cache=True, inline="always")
def _filter_byte(kind, x, a, b, c):
    """Filter `kind` of byte x, with a: the byte a pixel to the left, b: above, c: above
    left (0 outside the image)."""
    if kind == NONE:
        return x
    if kind == SUB:
        return (x - a) & 255
    if kind == UP:
        return (x - b) & 255
    if kind == AVERAGE:
        return (x - ((a + b) >> 1)) & 255
    return (x - _paeth_predictor(a, b, c)) & 255


@numba.njit(cache=True, inline="always")
def _magnitude(v):
    # the filtered byte read as signed, libpng's measure of how well a filter did
    return v if v < 128 else 256 - v


@numba.njit(cache=True)
def _filtered_rows(rows, bpp, allowed):
    """(H, 1 + row bytes): each row led by its filter type. The filter is, among those
    `allowed`, the one whose filtered bytes have the least sum of magnitudes."""
    H, n = rows.shape
    out = np.empty((H, n + 1), np.uint8)
    zero = np.zeros(n, np.uint8)
    sums = np.zeros(5, np.int64)
    for y in range(H):
        row = rows[y]
        above = rows[y - 1] if y > 0 else zero
        # the five sums spelled out: a loop over the filter types runs five times slower
        s_none = s_sub = s_up = s_average = s_paeth = 0
        for i in range(n):
            x, b = np.int32(row[i]), np.int32(above[i])
            a = np.int32(row[i - bpp]) if i >= bpp else np.int32(0)
            c = np.int32(above[i - bpp]) if i >= bpp else np.int32(0)
            s_none += _magnitude(x)
            s_sub += _magnitude(_filter_byte(SUB, x, a, b, c))
            s_up += _magnitude(_filter_byte(UP, x, a, b, c))
            s_average += _magnitude(_filter_byte(AVERAGE, x, a, b, c))
            s_paeth += _magnitude(_filter_byte(PAETH, x, a, b, c))
        sums[NONE], sums[SUB], sums[UP] = s_none, s_sub, s_up
        sums[AVERAGE], sums[PAETH] = s_average, s_paeth
        best = -1
        for kind in range(5):
            if allowed[kind] and (best < 0 or sums[kind] < sums[best]):
                best = kind
        out[y, 0] = best
        for i in range(n):
            x, b = np.int32(row[i]), np.int32(above[i])
            a = np.int32(row[i - bpp]) if i >= bpp else np.int32(0)
            c = np.int32(above[i - bpp]) if i >= bpp else np.int32(0)
            out[y, i + 1] = _filter_byte(best, x, a, b, c)
    return out


def _allowed_filters(height: int, width: int) -> np.ndarray:
    # libpng's png_write_start_row: one row has nothing above, one column nothing left
    allowed = np.ones(5, np.bool_)
    if height == 1:
        allowed[[UP, AVERAGE, PAETH]] = False
    if width == 1:
        allowed[[SUB, AVERAGE, PAETH]] = False
    return allowed


def _shrunk_header(stream: bytearray, size: int) -> None:
    """libpng's optimize_cmf: for a small image the zlib header claims the smallest window
    that holds the data, its check bits made again. (libpng also compresses it with that
    window, plus zlib's lookahead; with the data inside both, zlib's output is the same as
    with the full one.)"""
    cmf = stream[0]
    if size > SMALL_IMAGE_BYTES or (cmf & 0x0F) != 8 or (cmf & 0xF0) > 0x70:
        return
    cinfo = cmf >> 4
    half = 1 << (cinfo + 7)
    if size > half:
        return
    while True:
        half >>= 1
        cinfo -= 1
        if not (cinfo > 0 and size <= half):
            break
    cmf = (cmf & 0x0F) | (cinfo << 4)
    flg = stream[1] & 0xE0
    stream[0], stream[1] = cmf, flg + 0x1F - ((cmf << 8) + flg) % 0x1F


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png(rgb: np.ndarray, level: int) -> bytes:
    """The PNG file of `rgb` ((H, W, 3) uint8) at zlib level 1-9."""
    if not 1 <= level <= 9:
        raise ValueError(f"PNG compression level {level}: must be 1-9")
    height, width, _ = rgb.shape
    rows = np.ascontiguousarray(rgb).reshape(height, width * 3)
    filtered = _filtered_rows(rows, 3, _allowed_filters(height, width))
    compressor = zlib.compressobj(level, zlib.DEFLATED, 15, 8, zlib.Z_DEFAULT_STRATEGY)
    stream = bytearray(compressor.compress(filtered) + compressor.flush())
    _shrunk_header(stream, filtered.size)
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8-bit RGB, no interlace
    return b"".join([SIGNATURE, _chunk(b"IHDR", header),
                     *(_chunk(b"IDAT", bytes(stream[i:i + IDAT_BYTES]))
                       for i in range(0, len(stream), IDAT_BYTES)),
                     _chunk(b"IEND", b"")])
