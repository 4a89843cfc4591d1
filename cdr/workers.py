"""Worker processes for the per-frame work (preparing frames, generating them), the same for
every caller: started from a fresh server process, and quiet on Ctrl-C."""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.forkserver
import signal
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager


def _quiet_worker(initializer: Callable | None) -> None:
    # Ctrl-C reaches the whole process group: the caller stops the pool and says so in one
    # line; each worker would print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if initializer is not None:
        initializer()


@contextmanager
def _ctrl_c_ignored():
    """Ctrl-C ignored here, and so in the processes started meanwhile (they inherit that):
    it would stop one mid-import with a traceback of its own."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _has_forkserver() -> bool:
    return sys.platform.startswith("linux") and "forkserver" in mp.get_all_start_methods()


def _context(preload: str):
    """Where the workers come from: on Linux a server process, started here once per
    process, that imports `preload` once, single-threaded, before it forks the first worker;
    elsewhere spawned processes."""
    if not _has_forkserver():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([preload])
    with _ctrl_c_ignored():
        multiprocessing.forkserver.ensure_running()
    return ctx


def _pool(ctx, num_workers: int, initializer: Callable | None):
    return ctx.Pool(num_workers, initializer=_quiet_worker, initargs=(initializer,))


def _taken(pending: deque) -> Iterator:
    """The items of `pending`, each taken out as it is yielded: one taker and another, in
    another thread, never get the same item (popleft is atomic)."""
    while True:
        try:
            yield pending.popleft()
        except IndexError:
            return


def worker_pool(num_workers: int, preload: str, initializer: Callable | None = None):
    """A pool of `num_workers` processes forked from a server process (spawned where there
    is no forkserver), not from the caller: a process forked after torch or OpenCV ran their
    thread pools inherits broken ones and can hang. The server imports `preload` once."""
    ctx = _context(preload)
    with _ctrl_c_ignored():
        return _pool(ctx, num_workers, initializer)


def map_unordered(job: Callable, items: Iterable, num_workers: int, preload: str,
                  initializer: Callable | None = None) -> Iterator:
    """job(item) for every item, in any order: by a `worker_pool`, and by this process while
    the pool starts. The pool's server imports `preload` before it forks the first worker
    (about 0.65 s for the generator, a fifth of 60 frames' time on two cores), and this
    process would only wait meanwhile. The workers start once this process has done its
    first item: what a first item compiles and caches on disk (the generator's numba
    kernels, half a minute in a fresh checkout) is then compiled once, and the workers load
    it. Spawned workers need no server: there the pool does all."""
    pending = deque(items)
    if not _has_forkserver():
        with worker_pool(num_workers, preload, initializer) as pool:
            yield from pool.imap_unordered(job, pending)
        return
    ctx = _context(preload)
    first_done = threading.Event()

    def start():
        pool = _pool(ctx, num_workers, initializer)
        first_done.wait()
        # the workers start on the items left; this process ends the job it is doing, and
        # takes no other
        return pool, pool.imap_unordered(job, _taken(pending))

    with ThreadPoolExecutor(1, thread_name_prefix="cdr-worker-pool") as starter:
        starting = starter.submit(start)
        try:
            for item in _taken(pending):
                result = job(item)
                first_done.set()
                yield result
                if starting.done():
                    break
        except BaseException:  # a job's error, Ctrl-C, or the caller stopped early
            first_done.set()
            if starting.exception() is None:
                starting.result()[0].terminate()
            raise
        first_done.set()  # (no items at all)
    pool, results = starting.result()
    with pool:
        yield from results
