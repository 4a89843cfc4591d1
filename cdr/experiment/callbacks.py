"""The project's two Hydra callbacks (conf/hydra/default.yaml):

- `PrepareBeforeFanOut`: before the jobs of a multirun start, the main process prepares the
  caches they share, so parallel jobs (joblib, SLURM) only read them.
- `SweepCallback`: at the end of a multirun, the paper's figures and a table
  (`cdr.experiment.sweep`)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from cdr.experiment.resolvers import register_resolvers
from cdr.experiment.sweep import collect

log = logging.getLogger(__name__)

#: config keys whose sweep gives the jobs different data: nothing shared to prepare
DATA_KEYS = ("data", "paths")


class ProjectCallback(Callback):
    """A launcher that runs the jobs in other processes (joblib, SLURM) sends them Hydra's
    callbacks, pickled, before it resolves their configs there: unpickling registers the
    config resolvers in that process (the entry points register them in their own)."""

    def __setstate__(self, state: dict) -> None:
        register_resolvers()
        self.__dict__.update(state)


class PrepareBeforeFanOut(ProjectCallback):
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
        from cdr.experiment.run import prepare_caches

        try:
            prepare_caches(config)
        except Exception as err:  # each job prepares (and reports the problem) on its own
            log.warning("preparing the data before the jobs failed (%s); the jobs prepare it",
                        " ".join(str(err).split()))


class SweepCallback(ProjectCallback):
    """At the end of a multirun: figures and table; failed jobs listed, exit code 1."""

    def on_multirun_end(self, config, **kwargs) -> None:
        summary = collect(Path(config.hydra.sweep.dir))
        print(f"sweep figures and table in {summary.folder}", file=sys.stderr)
        if summary.failed:
            for job in summary.failed:
                print(f"job {job.folder.name} {job.status}: {job.error or 'no result'}",
                      file=sys.stderr)
            raise SystemExit(1)
