"""The C heap of a process that renders frames. Every frame allocates and frees the same few
tens of megabytes (images, depth maps, ray and pixel tables); by default glibc maps each
large block afresh and unmaps it when freed, so the next frame touches new pages, a page
fault per 4 kB (about a fifth of a frame's time). Served from the heap and not trimmed, the
blocks are reused. Elsewhere (other C libraries) this is a no-op. Set in the generator's
workers, and in a caller's process only where it asked for no workers: the allocator of a
training process is its own."""

from __future__ import annotations

import ctypes
import functools
import sys

#: glibc's mallopt parameters
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: blocks below this come from the heap (glibc's largest threshold on 64-bit systems)
MMAP_THRESHOLD = 32 << 20
#: free memory at the heap's top handed back to the system beyond this
TRIM_THRESHOLD = 1 << 30


@functools.cache
def keep_freed_memory() -> None:
    """Once per process: serve large blocks from the heap and keep what is freed there."""
    if not sys.platform.startswith("linux"):
        return
    mallopt = getattr(ctypes.CDLL(None), "mallopt", None)
    if mallopt is not None:
        mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)
