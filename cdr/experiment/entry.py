"""What every entry point (train.py, eval.py, prepare.py, predict.py) runs its Hydra main
under: every error a user can fix as one line and exit code 2 — Hydra's own config errors
(an unknown key, an option that does not exist) included — and Ctrl-C as one line and exit
code 130."""

from __future__ import annotations

import os
from collections.abc import Callable
from contextlib import contextmanager

from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

from cdr.errors import fail, one_line_errors
from cdr.experiment.resolvers import register_resolvers

#: lines of Hydra's messages that say nothing about this error, or advise what the project
#: refuses (`+key` for a key no code reads)
_NOISE = ("full_key:", "object_type=", "reference_type=", "To append to your config use",
          "Set the environment variable HYDRA_FULL_ERROR")


def hydra_error_line(err: BaseException) -> str:
    """Hydra's (or OmegaConf's) multi-line message as one line: its config search path and
    key details dropped, a list of available options joined with commas."""
    text = str(err)
    if err.__cause__ is not None and str(err.__cause__) not in text:
        text += "\n" + str(err.__cause__)
    parts: list[str] = []
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("Config search path"):
            break
        if not line or line.startswith(_NOISE):
            continue
        if raw.startswith("\t") and parts and parts[-1].endswith((":", ",")):
            parts[-1] += f" {line},"
            continue
        parts.append(line)
    line = "; ".join(part.rstrip(",.") for part in parts)
    # OmegaConf's words for a key the config does not have
    return line.replace("is not in struct", "is not a setting (--help lists them)")


#: whether the user set HYDRA_FULL_ERROR=1 (then Hydra's tracebacks stay)
_traceback_asked = False
#: the user's own HYDRA_FULL_ERROR, for the processes a run starts: they inherit cli's 1 (a
#: DDP rank runs the script again with this environment), which the user did not ask for
USER_FULL_ERROR = "CDR_USER_HYDRA_FULL_ERROR"


@contextmanager
def one_line():
    """`cdr.errors.one_line_errors`, and Hydra's and OmegaConf's errors (a mandatory value
    missing, an interpolation that fails) as one line too, exit code 2: around a main's body,
    so Hydra does not log the job as failed besides."""
    with one_line_errors():
        try:
            yield
        except (HydraException, OmegaConfBaseException) as err:
            if _traceback_asked:
                raise
            fail(hydra_error_line(err))


def cli(hydra_main: Callable) -> None:
    """Run a `@hydra.main` function: the config resolvers registered first, Hydra raises its
    composition errors (HYDRA_FULL_ERROR) instead of printing its own several lines, and they
    are one line (`one_line`)."""
    global _traceback_asked
    register_resolvers()
    asked = os.environ.setdefault(USER_FULL_ERROR, os.environ.get("HYDRA_FULL_ERROR", ""))
    _traceback_asked = asked == "1"
    os.environ["HYDRA_FULL_ERROR"] = "1"
    with one_line():
        hydra_main()
