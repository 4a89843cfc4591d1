"""Errors every layer raises for bad settings and bad data, and the one-line printer the
entry points wrap around their work (the bottom of the import graph)."""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager


class ConfigError(ValueError):
    """A bad setting; the message is one line that starts with the config key."""


class DataError(ValueError):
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


@contextmanager
def one_line_errors():
    """Bad data or a bad setting: print its one-line message once and exit with code 2,
    instead of a traceback."""
    try:
        yield
    except (DataError, ConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
