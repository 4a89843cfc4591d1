"""The worker pool of preparation: a function over frames, in worker processes."""

from __future__ import annotations

import sys
from collections.abc import Callable

import torch
from tqdm import tqdm

from cdr.workers import worker_pool

#: the module the pool's server imports once for its workers: preparation and everything the
#: workers run (frame processing, crops), so no worker imports torch or OpenCV on its own
PRELOAD = "cdr.data.prepare"


def _init_worker():
    import cv2
    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def map_frames(fn: Callable, items: list, num_workers: int, desc: str):
    """Ordered results of fn over items, in worker processes when num_workers > 0."""
    if num_workers == 0 or len(items) <= 1:
        for item in tqdm(items, desc=desc, unit="frame", leave=False, file=sys.stderr):
            yield fn(item)
        return
    with worker_pool(num_workers, PRELOAD, _init_worker) as pool:
        it = pool.imap(fn, items, chunksize=4)
        yield from tqdm(it, total=len(items), desc=desc, unit="frame", leave=False,
                        file=sys.stderr)
