"""What this process computed from files, kept while the files are unchanged.

A sweep runs its jobs one after another in one process, and every job opens the same data:
the synthetic frames, the inputs of the object table, the table, the crops, the feature
store. Each job still checks them, but what this process hashed, checked or read before is
not hashed, checked or read again while its files are unchanged: a stat call per file.

A file is unchanged while its signature is: device, inode, size, and the modification and
status-change times in nanoseconds. Writing, truncating or replacing a file, or setting its
times back (`os.utime`), sets its status-change time to the clock's current time, which
nothing can set back. A value is kept only when its files were last changed at least
`SETTLED_NS` before it was computed, so that a change within the same tick of the file
system's clock (a few milliseconds; seconds on some network file systems) cannot leave the
signature as it was."""

from __future__ import annotations

import os
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from pathlib import Path

#: how long before a computation its files must have been changed for its value to be kept
SETTLED_NS = 2_000_000_000


def signature(path: str | os.PathLike) -> tuple | None:
    """(device, inode, size, modification time, status-change time) of a file, or None when
    it cannot be stat'ed (missing)."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns


def signatures(paths) -> tuple:
    return tuple(map(signature, paths))


def settled(found: tuple, started: int) -> bool:
    """Whether every file of the signatures `found` (None: missing) was last changed at
    least SETTLED_NS before `started` (time.time_ns()), so a value computed from them since
    can be kept."""
    return all(s is None or s[4] < started - SETTLED_NS for s in found)


def _always(value) -> bool:
    return True


class FileMemo:
    """Values computed from files, each kept with the signatures its files had before it was
    computed and returned while they are the same; the least recently used go beyond
    `max_entries` (None: no bound)."""

    def __init__(self, max_entries: int | None = None):
        self.max_entries = max_entries
        #: key -> (the files' signatures, the value)
        self._entries: OrderedDict = OrderedDict()

    def get(self, key, paths: Iterable, compute: Callable, keep: Callable = _always):
        """The value kept under `key` when the files `paths` are unchanged since it was
        computed, else `compute()`, kept when `keep(value)` and the files had settled."""
        started = time.time_ns()
        found = signatures(paths)
        entry = self._entries.get(key)
        if entry is not None and entry[0] == found:
            self._entries.move_to_end(key)
            return entry[1]
        value = compute()
        if keep(value) and settled(found, started):
            self._entries[key] = (found, value)
            self._entries.move_to_end(key)
            if self.max_entries is not None and len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)
        else:
            self._entries.pop(key, None)
        return value


_WHOLE_FOLDERS = FileMemo()


def checked_whole(folder: Path, names: Iterable[str], manifest: str,
                  check: Callable[[], str | None]) -> str | None:
    """`check()`, a folder's check against its manifest (None: whole), unless this process
    found the folder whole before and neither the manifest nor a file of `names` changed
    since."""
    paths = [folder / manifest, *(folder / name for name in names)]
    return _WHOLE_FOLDERS.get(str(folder), paths, check, keep=lambda problem: problem is None)
