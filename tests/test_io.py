"""The bottom leaf cdr/io.py: atomic writes give files the process umask's mode, and the
cache lock says what it waits for (issue 15, defect 10)."""

from __future__ import annotations

import os
import stat
import threading
import time

import numpy as np
from filelock import FileLock

from cdr.io import atomic_save_npy, atomic_write_json, atomic_write_text, cache_lock


def test_atomic_writes_follow_the_umask(tmp_path):
    previous = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "a")
        atomic_write_json(tmp_path / "b.json", {"b": 1})
        atomic_save_npy(tmp_path / "c.npy", np.zeros(3))
        os.umask(0o077)
        atomic_write_text(tmp_path / "private.txt", "p")
    finally:
        os.umask(previous)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.iterdir()}
    # as open() creates files: 0o666 less the umask (mkstemp alone gives 0o600)
    assert modes == {"a.txt": 0o644, "b.json": 0o644, "c.npy": 0o644, "private.txt": 0o600}


def test_a_held_cache_lock_says_what_it_waits_for(tmp_path, capfd):
    path = tmp_path / ".lock"
    with cache_lock(path, "nothing"):  # free: taken at once, silently
        pass
    assert capfd.readouterr().err == ""
    other = FileLock(str(path))  # another process's lock (flock: another open file)
    other.acquire()
    entered = threading.Event()

    def wait_for_it():
        with cache_lock(path, "the object table of tiny"):
            entered.set()

    waiter = threading.Thread(target=wait_for_it)
    waiter.start()
    time.sleep(0.5)
    assert not entered.is_set()
    other.release()
    waiter.join(10)
    assert entered.is_set()
    assert capfd.readouterr().err == (f"waiting for {path} (another process is building the "
                                      "object table of tiny)\n")
