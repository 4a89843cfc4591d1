"""What a training job writes beside its checkpoints: run.json (code, packages, overrides,
the tested checkpoint), failed.json, metrics.json and predictions.csv, the one-line summary of
its test, and its settings beside its metrics in TensorBoard."""

from __future__ import annotations

import json
import math
import traceback
from pathlib import Path

import lightning as L
from lightning.pytorch.loggers import TensorBoardLogger

from cdr.data.prepare import Prepared
from cdr.experiment.results import git_commit, metrics_by_split, package_versions, write_results
from cdr.experiment.specs import JobSpec, RunSpec
from cdr.io import atomic_write_json
from cdr.method.metrics import scalars


def write_run_json(job: JobSpec) -> None:
    """run.json: the code and packages a run was started with, and its overrides; a resumed
    run keeps them and adds the code and packages of each resume."""
    code = {"git_commit": git_commit(), "packages": package_versions()}
    path = job.output_dir / "run.json"
    if job.resume and path.is_file():
        info = json.loads(path.read_text())
        info["resumes"] = [*info.get("resumes", []),
                           {**code, "overrides": list(job.resume_overrides)}]
    else:
        info = {**code, "overrides": list(job.overrides)}
    atomic_write_json(path, info)


def record_tested_checkpoint(out: Path, tested: dict) -> None:
    """run.json names the checkpoint metrics.json was computed from (`checkpoint_record`),
    as metrics.json does."""
    info = json.loads((out / "run.json").read_text())
    atomic_write_json(out / "run.json", {**info, "tested": tested})


def write_failure(out: Path, err: Exception, overrides) -> None:
    """failed.json: why a job stopped, for the sweep's table of failed jobs."""
    atomic_write_json(out / "failed.json", {
        "error": " ".join(f"{type(err).__name__}: {err}".split()),
        "overrides": list(overrides), "traceback": traceback.format_exc()})


def write_test_results(out: Path, model, prepared: Prepared, run: dict) -> None:
    """metrics.json (all test objects, and per source split of the table) and
    predictions.csv of the model's last test."""
    splits = prepared.load_table()["split"]
    write_results(out, model.test_results, model.test_predictions, by_split=metrics_by_split(
        model.test_predictions, splits, model.with_sigma), run=run)


def side_by_side(results: dict) -> str:
    """One line: the model's weighted (unweighted) test MAE beside the pinhole priors' on the
    same objects and Monodepth2's on its objects (with the model's on those)."""
    def mae(r: dict) -> str:
        return f"{r['mae_weighted']:.3f} m ({r['mae_unweighted']:.3f} m unweighted)"

    parts = [f"CDR {mae(results)} on {results['n']} objects"]
    for key, label in (("prior", "pinhole prior, training heights"),
                       ("prior_kitti", "pinhole prior, KITTI heights")):
        if results.get(key, {}).get("n"):
            parts.append(f"{label} {mae(results[key])}")
    baseline = results.get("baseline", {})
    if baseline.get("n"):
        parts.append(f"Monodepth2-like {mae(baseline)} on its {baseline['n']} objects (CDR "
                     f"{baseline['cdr_on_same_objects']['mae_weighted']:.3f} m on them)")
    return "weighted MAE: " + " | ".join(parts)


def log_hparams(trainer: L.Trainer, spec: RunSpec, results: dict, metric: float) -> None:
    """The run's settings beside its final metrics (TensorBoard's HPARAMS tab)."""
    params = spec.hyperparameters()
    metrics = {f"hp/{k.replace('/', '_')}": v for k, v in scalars(results, "test").items()
               if k.count("/") == 1}
    if math.isfinite(metric):
        metrics[f"hp/{spec.job.optimized_metric.replace('/', '_')}"] = metric
    for logger in trainer.loggers:
        if isinstance(logger, TensorBoardLogger):
            logger.log_hyperparams(params, metrics=metrics)
        else:
            logger.log_hyperparams(params)
