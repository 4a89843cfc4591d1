"""Scaling out (README "Scaling out"): what the project adds to the engines it uses, Hydra's
Optuna sweeper and submitit / joblib launchers and Lightning's DDP.

- `PrepareBeforeFanOut`, a Hydra callback: before the jobs of a multirun start, the main
  process prepares the caches they share, so parallel jobs (joblib, SLURM) only read them.
- `check_launch`: refuses the two DDP launches whose processes would not run this project's
  job (see its docstring).
- `is_global_zero`: whether this process writes a run's files (under DDP every process runs
  the whole job; one writes)."""

from __future__ import annotations

import logging
from pathlib import Path

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.experimental.callback import Callback
from lightning.fabric.utilities.rank_zero import rank_zero_only
from omegaconf import DictConfig

from cdr.errors import ConfigError

log = logging.getLogger(__name__)

#: config keys whose sweep gives the jobs different data: nothing shared to prepare
DATA_KEYS = ("data", "paths")


def is_global_zero() -> bool:
    """Global rank 0. Read from the launch's environment (LOCAL_RANK, SLURM_PROCID, ...) and
    set by Lightning once a Trainer exists, so it holds before the trainer is built too."""
    return rank_zero_only.rank == 0


class PrepareBeforeFanOut(Callback):
    """At the start of a multirun: create the log folder (the Optuna study's SQLite file lives
    there) and build the base config's caches: generated synthetic data, the object table,
    the crops and, with `fast_path`, the feature store. Crops of a swept crop setting are
    built by the first job that needs them; the caches' file lock makes the others wait and
    reuse them. A sweep over the data itself (`data=`, `paths.`) shares nothing: skipped."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        Path(config.paths.log_dir).mkdir(parents=True, exist_ok=True)
        overrides = OverridesParser.create().parse_overrides(list(config.hydra.overrides.task))
        swept = [o.key_or_group for o in overrides if o.is_sweep_override()]
        swept += list(config.hydra.sweeper.get("params") or {})  # an experiment's own sweep
        if {key.split(".")[0].split("/")[0] for key in swept} & set(DATA_KEYS):
            return
        from cdr.run import prepare_caches

        try:
            prepare_caches(config)
        except Exception as err:  # each job prepares (and reports the problem) on its own
            log.warning("preparing the data before the jobs failed (%s); the jobs prepare it",
                        " ".join(str(err).split()))


def check_launch(trainer, in_multirun: bool) -> None:
    """Refuse DDP launches that would not run this job in every process:
    - spawned workers (ddp_spawn, ddp_fork, ddp_notebook) run fit and test, but the test
      results and predictions they compute stay in them;
    - inside a Hydra multirun, Lightning starts the other processes of `strategy=ddp` by
      re-running the command line, which is the whole sweep. There, the processes must come
      from the cluster: the SLURM launcher (one task per device)."""
    from lightning.pytorch.strategies.launchers import (
        _MultiProcessingLauncher,
        _SubprocessScriptLauncher,
    )

    launcher = getattr(trainer.strategy, "launcher", None)
    if isinstance(launcher, _MultiProcessingLauncher):
        raise ConfigError("trainer.strategy: spawned DDP workers keep the test results; use "
                          "strategy=ddp (trainer=ddp)")
    if (in_multirun and isinstance(launcher, _SubprocessScriptLauncher)
            and launcher.num_processes > 1
            and not trainer.strategy.cluster_environment.creates_processes_externally):
        raise ConfigError("trainer.strategy: DDP in a multirun needs its processes started by "
                          "SLURM (hydra/launcher=slurm); Lightning would re-run the whole sweep "
                          "in each process")
