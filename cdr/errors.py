"""Errors every layer raises for bad settings and bad data, and the one-line printer the
entry points wrap around their work (the bottom of the import graph)."""

from __future__ import annotations

import errno
import os
import re
import sys
from contextlib import contextmanager


class UserError(Exception):
    """An error the user caused (a setting, a file, a checkpoint, weights) and can fix: the
    entry points print its one-line message instead of a traceback."""


class ConfigError(UserError, ValueError):
    """A bad setting; the message is one line that starts with the config key."""


class DataError(UserError, ValueError):
    """Bad input data. `str(err)` is a single line: "<file>: <what is wrong>"."""

    def __init__(self, path: str | os.PathLike, problem: str, reason: str = "bad_input"):
        self.path = str(path)
        self.problem = problem
        #: short machine-readable key under which the summary counts this problem
        self.reason = reason
        super().__init__(f"{self.path}: {problem}")


class MachineError(UserError):
    """A fault of the machine, not of the code or the data: no space left, a read-only or
    not-writable folder, a name too long. One line naming the path and what to do."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = str(path)
        super().__init__(f"{self.path}: {problem}")


#: errno -> what it means and what to do
MACHINE_FAULTS = {
    errno.ENOSPC: "no space left on the device; free some, or choose a folder on another disk "
                  "(paths.cache_dir=..., paths.log_dir=...)",
    errno.EDQUOT: "disk quota exceeded; free some space, or choose a folder on another disk "
                  "(paths.cache_dir=..., paths.log_dir=...)",
    errno.EROFS: "read-only file system; choose a writable folder (paths.cache_dir=..., "
                 "paths.log_dir=...)",
    errno.EACCES: "permission denied; make it writable (readable) for this user, or choose "
                  "another folder (paths.cache_dir=..., paths.log_dir=...)",
    errno.EPERM: "operation not permitted; make it writable for this user, or choose another "
                 "folder (paths.cache_dir=..., paths.log_dir=...)",
    errno.ENAMETOOLONG: "a file or folder name is too long for the file system (most allow "
                        "255 bytes a name); use shorter names",
}


def machine_error(err: BaseException, path: str | os.PathLike | None = None
                  ) -> MachineError | None:
    """The MachineError of an OSError that is one of the machine's faults, else None.
    numpy reports a write the disk cut short as "N requested and M written" without an errno:
    that is a full disk too. `path` names the file when the error does not."""
    if isinstance(err, MachineError):
        return err
    if not isinstance(err, OSError):
        return None
    code = err.errno
    if code is None and re.search(r"\d+ requested and \d+ written", str(err)):
        code = errno.ENOSPC
    if code not in MACHINE_FAULTS:
        return None
    return MachineError(err.filename or path or "?", MACHINE_FAULTS[code])


def check_choice(key: str, value, allowed) -> str:
    """`value` if it is one of `allowed`, else a ValueError naming the key: the one check of a
    setting that takes one of several values, and its one message format."""
    if value not in allowed:
        raise ValueError(f"{key}: must be one of {', '.join(map(str, allowed))}; got {value!r}")
    return value


def load_failure(err: BaseException) -> str:
    """Why `torch.load` could not read a file, in one short line: the unpickler's own complaint
    or the first sentence of the message, never torch's advice to retry with
    weights_only=False (which would run whatever code a foreign file holds)."""
    text = " ".join(str(err).split())
    unpickler = re.search(r"WeightsUnpickler error: (.*?)(?: Check the documentation|$)", text)
    text = unpickler.group(1) if unpickler else text.split(". ")[0].rstrip(".")
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def fail(message: str, code: int = 2):
    """Print `error: <message>` as one line on stderr and exit with `code`. Through tqdm, so
    that a progress bar the error interrupted does not share its line."""
    from tqdm import tqdm

    tqdm.write(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    sys.exit(code)


@contextmanager
def one_line_errors():
    """An error the user caused (UserError: bad data, a bad setting, an unreadable checkpoint
    or weights file) or a fault of the machine (no space, a read-only folder, ...): print its
    one-line message once and exit with code 2, instead of a traceback. Ctrl-C: one line, exit
    code 130 (every cache and result is written atomically: nothing half-written is left)."""
    try:
        yield
    except UserError as err:
        fail(str(err))
    except OSError as err:
        fault = machine_error(err)
        if fault is None:
            raise
        fail(str(fault))
    except KeyboardInterrupt:
        fail("interrupted (Ctrl-C); nothing half-written was left: run the same command "
             "again to go on from the caches (a training run: resume=<run folder>)", 130)
