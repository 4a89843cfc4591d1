"""Seeds of the project's random draws, derived from tuples of integers (the run seed, an
epoch, a batch, a view ...) through NumPy's SeedSequence, so neighbouring tuples give unrelated
streams and a draw can be repeated from its tuple alone (resumed runs, DDP shares)."""

from __future__ import annotations

import numpy as np


def derived_seed(*parts: int, bits: int = 32) -> int:
    """A `bits`-bit (32 or 64) seed from the integers `parts`."""
    dtype = {32: np.uint32, 64: np.uint64}[bits]
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1, dtype)[0])
