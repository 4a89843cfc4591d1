"""Finished jobs, found again (`reuse_finished=true`): a job whose resolved config equals a
finished job's, on the same code, takes that job's results instead of training again.

Sweeps repeat jobs: the paper's fixed setting (base decoder, WKLD, crop factor 0.3, β 0.99,
random downsampling) is one series of Figures 3b, 3c, 4a and 4b, and rnd / MSE is in 3a and
3b. With the same seed, data caches and code, such a job gives the same numbers (that is
what the fast path's fixed feature store and seeding are for), so training it again only
costs time. Every job that writes its test results records itself in
`<paths.log_dir>/finished_jobs/<key>.json`; the key is a digest of

- the resolved config with the job's own output folder, the log folder and the task name
  replaced by placeholders (they name where results go, not what they are), and without
  `resume`, `reuse_finished`, `caches_only` (and Hydra's own node);
- the code: the git commit and, when tracked files have uncommitted changes, a digest of
  `git diff HEAD` (untracked files are not seen: commit new modules before relying on this).

A reused job's folder gets the finished job's metrics.json and predictions.csv, with
`run.reused_from` naming the folder they came from (its checkpoint stays there), and no
TensorBoard events of its own; a job whose own folder holds the finished results (a make
target run again into the same sweep folders) keeps them as they are. Without git there is
no key and every job trains."""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import subprocess
from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict

from cdr.experiment.results import PROJECT_ROOT, git_commit
from cdr.io import atomic_path, atomic_write_json

log = logging.getLogger(__name__)

#: where a job's results go, not what they are: the same for every job in its key
PLACEHOLDERS = {"paths.output_dir": "<output_dir>", "paths.log_dir": "<log_dir>",
                "task_name": "<task_name>"}
#: keys that change how a job runs, not its results
NOT_IN_KEY = ("resume", "reuse_finished", "caches_only", "hydra")
INDEX = "finished_jobs"
#: the files a reused job gets from the finished one (what sweeps and eval read)
RESULT_FILES = ("metrics.json", "predictions.csv")


def code_identity(root: Path = PROJECT_ROOT) -> str | None:
    """The commit, and a digest of the uncommitted changes to tracked files; None without git."""
    commit = git_commit(root)
    if commit.startswith("unknown"):
        return None
    if not commit.endswith("+dirty"):
        return commit
    try:
        diff = subprocess.run(["git", "diff", "HEAD", "--binary"], cwd=root,
                              capture_output=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{commit}:{hashlib.sha256(diff).hexdigest()[:16]}"


def job_key(cfg: DictConfig, code: str | None = None) -> str | None:
    """The digest that finds a finished job with this job's config and code (None: no git)."""
    code = code if code is not None else code_identity()
    if code is None:
        return None
    plain = cfg.copy()
    with open_dict(plain):
        for dotted, placeholder in PLACEHOLDERS.items():
            OmegaConf.update(plain, dotted, placeholder, force_add=True)
        for key in NOT_IN_KEY:
            plain.pop(key, None)
    text = json.dumps({"config": OmegaConf.to_container(plain, resolve=True), "code": code},
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _entry(cfg: DictConfig, key: str) -> Path:
    return Path(cfg.paths.log_dir) / INDEX / f"{key}.json"


def record_finished(cfg: DictConfig, out: Path) -> None:
    """Note that the job in `out` finished with this config (after its metrics.json)."""
    key = job_key(cfg)
    if key is not None:
        atomic_write_json(_entry(cfg, key), {"folder": str(Path(out).resolve())})


def finished_job(cfg: DictConfig) -> Path | None:
    """The folder of a finished job with this config and code whose results are still there."""
    key = job_key(cfg)
    if key is None:
        log.warning("reuse_finished: no git checkout to identify the code; training")
        return None
    entry = _entry(cfg, key)
    if not entry.is_file():
        return None
    try:
        folder = Path(json.loads(entry.read_text())["folder"])
    except (OSError, ValueError, KeyError, TypeError):
        log.warning("reuse_finished: %s is unreadable; training", entry)
        return None
    if not all((folder / name).is_file() for name in RESULT_FILES):
        return None
    return folder


def finished_here(cfg: DictConfig, source: Path) -> bool:
    """The finished job is this job's own folder (a make target run again with its fixed
    sweep folders): its results stay as they are."""
    return source == Path(cfg.paths.output_dir).resolve()


def _optimized_metric(cfg: DictConfig, metrics: dict) -> float:
    """The metric a sweeper optimises, as a finished job's metrics.json recorded it."""
    return float(metrics["run"]["optimized_metric"][cfg.optimized_metric])


def kept_results(cfg: DictConfig, out: Path) -> float:
    """The optimized metric of the finished results already in `out` (finished_here), left
    as they are."""
    metrics = json.loads((out / "metrics.json").read_text())
    log.info("reuse_finished: this config and code finished in this folder before; its "
             "results kept, nothing trained")
    return _optimized_metric(cfg, metrics)


def reuse_results(cfg: DictConfig, source: Path, out: Path) -> float:
    """Give `out` the results of the finished job in `source`; returns its optimized metric."""
    metrics = json.loads((source / "metrics.json").read_text())
    metrics["run"]["reused_from"] = str(source)
    for name in RESULT_FILES[1:]:
        with atomic_path(out / name) as tmp:
            shutil.copyfile(source / name, tmp)
    atomic_write_json(out / "metrics.json", metrics)
    log.info("reuse_finished: this config and code finished in %s; its results copied, "
             "nothing trained", source)
    return _optimized_metric(cfg, metrics)
