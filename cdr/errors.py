"""Errors every layer raises for bad settings and bad data, and the one-line printer the
entry points wrap around their work (the bottom of the import graph)."""

from __future__ import annotations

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


def check_choice(key: str, value, allowed) -> str:
    """`value` if it is one of `allowed`, else a ValueError naming the key."""
    if value not in allowed:
        raise ValueError(f"{key} must be one of {', '.join(allowed)}; got {value!r}")
    return value


def load_failure(err: BaseException) -> str:
    """Why `torch.load` could not read a file, in one short line: the unpickler's own complaint
    or the first sentence of the message, never torch's advice to retry with
    weights_only=False (which would run whatever code a foreign file holds)."""
    text = " ".join(str(err).split())
    unpickler = re.search(r"WeightsUnpickler error: (.*?)(?: Check the documentation|$)", text)
    text = unpickler.group(1) if unpickler else text.split(". ")[0].rstrip(".")
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


@contextmanager
def one_line_errors():
    """An error the user caused (UserError: bad data, a bad setting, an unreadable checkpoint
    or weights file): print its one-line message once and exit with code 2, instead of a
    traceback."""
    try:
        yield
    except UserError as err:
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        sys.exit(2)
