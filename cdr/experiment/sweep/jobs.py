"""The jobs of a sweep folder: their overrides, results and status, and the settings that
tell them apart."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import yaml

#: overrides that distinguish repeats, not settings
REPEAT_KEYS = ("seed",)


@dataclass
class Job:
    folder: Path
    overrides: dict[str, str]
    metrics: dict | None = None
    #: metrics.json's "run" (seed, balancing counts, timings)
    run: dict | None = None
    error: str | None = None
    #: its metrics.json says "trained": false (no training step): left out of the figures
    untrained: bool = False

    @property
    def status(self) -> str:
        if self.metrics:
            return "finished"
        return "untrained" if self.untrained else "failed" if self.error else "unfinished"


def read_jobs(sweep_dir: Path) -> list[Job]:
    """Every job folder (one with .hydra/) of a sweep, in job number order."""
    jobs = []
    for folder in sorted((p for p in sweep_dir.iterdir() if (p / ".hydra").is_dir()),
                         key=lambda p: (len(p.name), p.name)):
        overrides = yaml.safe_load((folder / ".hydra" / "overrides.yaml").read_text()) or []
        job = Job(folder, dict(o.split("=", 1) for o in overrides if "=" in o))
        if (folder / "metrics.json").is_file():
            result = json.loads((folder / "metrics.json").read_text())
            job.run = result.get("run") or {}
            if job.run.get("trained", True):
                job.metrics = result["metrics"]
            else:
                job.untrained = True
                job.error = "the model took no training step (metrics.json: \"trained\": false)"
        elif (folder / "failed.json").is_file():
            job.error = json.loads((folder / "failed.json").read_text())["error"]
        jobs.append(job)
    return jobs


def swept_keys(jobs: list[Job]) -> list[str]:
    """The override keys whose value differs between jobs, repeats excluded, in the order
    they first appear."""
    keys: list[str] = []
    for job in jobs:
        keys += [k for k in job.overrides if k not in keys]
    return [k for k in keys if k not in REPEAT_KEYS
            and len({job.overrides.get(k) for job in jobs}) > 1]


def series_name(job: Job, keys: list[str]) -> str:
    """The name of a job's series: its values of the swept keys."""
    return ", ".join(f"{k}={job.overrides.get(k, '-')}" for k in keys) or "runs"


def finished_by_series(jobs: list[Job], keys: list[str]) -> dict[str, list[Job]]:
    """The finished jobs of each series, every series named (in job order) even when none of
    its jobs finished."""
    by_series: dict[str, list[Job]] = {}
    for job in jobs:
        by_series.setdefault(series_name(job, keys), [])
        if job.metrics:
            by_series[series_name(job, keys)].append(job)
    return by_series
