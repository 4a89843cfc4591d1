"""The config resolvers of conf/ (`${cdr_run_dir:...}`, `${cdr_root:}`, ...), registered by
`register_resolvers()`: every entry point calls it before Hydra composes its config."""

from __future__ import annotations

import os
from pathlib import Path

from omegaconf import ListConfig, OmegaConf

from cdr import PROJECT_ROOT


def halving_widths(first: int, layers: int) -> ListConfig:
    """`layers` widths from `first`, each half the one before: the paper's shape of the
    regression block (512, 256, 128, 64, 32), so a search spans its depth and widths with two
    integers (conf/hparams_search/cdr_optuna.yaml). A ListConfig, not a list: OmegaConf.resolve
    (`--cfg job --resolve`) can set only config nodes in place of an interpolation."""
    return OmegaConf.create([int(first) >> i for i in range(int(layers))])


def resumed_folder(resume) -> str | None:
    """The run folder of `resume=<run folder>` (absolute), None without one or when it is no
    run folder (the job then says so, from a new folder)."""
    if resume in (None, "") or not (Path(str(resume)) / ".hydra" / "config.yaml").is_file():
        return None
    return os.path.abspath(str(resume))


_claimed_run_dirs: dict[str, str] = {}


def run_dir(resume, new: str) -> str:
    """hydra.run.dir: a resumed run goes on in its own folder, any other job in a new one.

    `new` is named by the start time to the second, so two jobs started in the same second (two
    shells, a script that starts runs in a loop) would share one folder and overwrite each
    other's checkpoints and metrics. The first job claims the folder by creating it (mkdir is
    atomic); a later one takes `<time>_1`, `<time>_2`, ... The claim is kept for the process, so
    every resolution of hydra.run.dir in one job gives the same folder."""
    resumed = resumed_folder(resume)
    if resumed:
        return resumed
    if new not in _claimed_run_dirs:
        _claimed_run_dirs[new] = _claim_new_folder(new)
    return _claimed_run_dirs[new]


def _claim_new_folder(path: str) -> str:
    """Create `path`, or `path_1`, `path_2`, ... where it exists; returns the one created."""
    candidate, n = path, 0
    while True:
        try:
            os.makedirs(candidate)
            return candidate
        except FileExistsError:
            n += 1
            candidate = f"{path}_{n}"


def output_subdir(resume) -> str | None:
    """hydra.output_subdir: none for a resumed run, whose .hydra/ keeps the config and the
    overrides it was started with."""
    return None if resumed_folder(resume) else ".hydra"


#: resolver name -> function, as conf/ uses them
RESOLVERS = {"cdr_run_dir": run_dir, "cdr_output_subdir": output_subdir,
             "cdr_root": lambda: str(PROJECT_ROOT), "cdr_halving_widths": halving_widths}


def register_resolvers() -> None:
    """Register every resolver conf/ uses (again: a no-op)."""
    for name, fn in RESOLVERS.items():
        if not OmegaConf.has_resolver(name):
            OmegaConf.register_new_resolver(name, fn)
