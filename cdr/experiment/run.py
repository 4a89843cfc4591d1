"""What the entry points run (the experiment wing, cdr/experiment/, is the only code that
knows Hydra; this module is its orchestration).

`run(cfg)` is one training job: prepare the data when its cache is missing, set the
DataModule up (balancing, class weights), build the model with those weights, fit, test the
best checkpoint, write the results, return the validation metric a sweeper optimises."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import instantiate
from omegaconf import DictConfig

from cdr.classes import NUM_CLASSES
from cdr.data.prepare import Prepared, prepare
from cdr.errors import ConfigError, machine_error
from cdr.experiment.checks import check_job_overrides
from cdr.experiment.distributed import check_launch, is_global_zero
from cdr.experiment.records import (
    log_hparams,
    record_tested_checkpoint,
    side_by_side,
    write_failure,
    write_run_json,
    write_test_results,
)
from cdr.experiment.resume import epochs_done, last_checkpoint, resumed_config
from cdr.experiment.reuse import (
    finished_here,
    finished_job,
    kept_results,
    record_finished,
    reuse_results,
)
from cdr.experiment.specs import DataSettings, JobSpec, RunSpec, started_overrides
from cdr.models.checkpoint import checkpoint_record
from cdr.training.checkpoints import AtomicCheckpointIO
from cdr.training.datamodule import CDRDataModule
from cdr.training.features import FeatureStore, feature_store
from cdr.training.module import CDRModule

log = logging.getLogger(__name__)


def prepare_data(settings: DataSettings) -> Prepared:
    """Generate the synthetic data when the preset asks for it and it is incomplete, then
    build (or reuse) the object table and the crop cache."""
    if settings.synthetic:
        from cdr.synthetic import ensure_dataset

        ensure_dataset(Path(settings.data.root), settings.synthetic, settings.data.num_workers)
    return prepare(settings.data, settings.crop)


def features(spec: RunSpec, prepared: Prepared, net) -> FeatureStore:
    """The fast path's feature store of this job (built once, then loaded)."""
    return feature_store(prepared, net, views=spec.aug_views,
                         augment=spec.datamodule.augment, seed=spec.features_seed)


def prepare_caches(cfg: DictConfig) -> None:
    """Every cache a job of this config reads: the prepared data and, on the fast path, the
    feature store (its key does not depend on the class weights: uniform ones here)."""
    spec = RunSpec.from_config(cfg, job=False)
    prepared = prepare_data(spec.prepare)
    if spec.fast_path and spec.module.image_features:
        # seeded as train() seeds before it builds the model: a random-init backbone gets the
        # same weights, so the job finds this store under its key
        L.seed_everything(spec.seed, workers=True, verbose=False)
        features(spec, prepared, CDRModule(**spec.module_kwargs([1.0] * NUM_CLASSES)).net)


def in_multirun() -> bool:
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def run(cfg: DictConfig) -> float:
    """One job. In a sweep a failing job is recorded as failed in its folder and returns NaN,
    so the other jobs and the sweep's figures go on (Hydra skips on_multirun_end when a job
    raises); alone, it raises."""
    check_job_overrides(cfg)
    cfg = resumed_config(cfg)
    if cfg.get("caches_only"):
        clock = time.time()
        prepare_caches(cfg)
        log.info("caches built or found in %.0f s (caches_only: nothing trained)",
                 time.time() - clock)
        return float("nan")
    out = Path(cfg.paths.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        spec = RunSpec.from_config(cfg)
        if cfg.get("reuse_finished") and (source := finished_job(cfg)) is not None:
            if finished_here(cfg, source):
                return kept_results(cfg, out)
            write_run_json(spec.job)
            return reuse_results(cfg, source, out)
        metric, finished = train(spec)
        if finished:
            record_finished(cfg, out)
        return metric
    except Exception as err:
        # the machine's faults (a full disk, a read-only folder) stop a sweep too: the next
        # jobs would meet them as well
        if not is_global_zero() or machine_error(err):
            raise
        write_failure(out, err, started_overrides(cfg))
        if not in_multirun():
            raise
        log.error("job failed: %s (details in %s)", err, out / "failed.json")
        return float("nan")


def train(spec: RunSpec) -> tuple[float, bool]:
    """Fit and test one job; (the validation metric a sweeper optimises, whether the job
    trained and wrote its test results, so it can be reused)."""
    job, out = spec.job, spec.job.output_dir
    if spec.threads:
        torch.set_num_threads(spec.threads)
        # Lightning's DDP launch sets torch's threads from OMP_NUM_THREADS (else from the
        # cores per process): keep this setting, in the processes it starts too
        os.environ["OMP_NUM_THREADS"] = str(spec.threads)
    L.seed_everything(spec.seed, workers=True, verbose=False)
    started = time.time()
    # under DDP every process runs this job; global rank 0 writes its files (checkpoints and
    # logs are Lightning's, written by rank 0 too)
    writer = is_global_zero()
    if writer:
        write_run_json(job)
    # under DDP, rank 0 prepares before trainer.fit starts the other processes (or, in a
    # multirun, PrepareBeforeFanOut did before the jobs): they find the caches built
    timings = {}
    clock = time.time()
    prepared = prepare_data(spec.prepare)
    timings["prepare_s"] = time.time() - clock
    datamodule = CDRDataModule(prepared, spec.protocol, spec.sampling,
                               **spec.datamodule_kwargs(), output_dir=out if writer else None)
    datamodule.setup("fit")  # balancing and class weights, before the model is built
    if job.test and not len(datamodule.test_rows):
        raise ConfigError(f"data: {prepared.table_path} has no test objects "
                          f"({datamodule.test_set['source']}); set data.splits.test, or "
                          "test=false")
    L.seed_everything(spec.seed, workers=True, verbose=False)
    model = CDRModule(**spec.module_kwargs(datamodule.class_weights, datamodule.camera(),
                                           datamodule.prior_heights()))
    # a head on the box inputs alone reads no features
    if spec.fast_path and spec.module.image_features:
        clock = time.time()
        store = datamodule.features = features(spec, prepared, model.net)
        timings["feature_store_s"] = time.time() - clock
        timings["feature_store"] = {"path": str(store.path), "built": store.built,
                                    "bytes": store.nbytes()}
    trainer = build_trainer(job)
    timings.update(fit(job, trainer, model, datamodule))
    # e.g. trainer.limit_train_batches=0: the metrics of a model that never took a step are
    # marked, and sweeps leave them out of their figures
    trained = trainer.global_step > 0
    if not trained:
        log.warning("no training step was taken: the results are marked \"trained\": false")
    best = best_checkpoint(trainer)
    if best is None:
        log.warning("no best checkpoint (e.g. a fast dev run): testing the current weights")
    metric = optimized_metric(job, trainer, model, datamodule, best)
    if not job.test:
        return metric, False
    trainer.test(model, datamodule=datamodule, ckpt_path=best, verbose=False)
    if not is_global_zero():
        return metric, False
    tested = checkpoint_record(best) if best else {"checkpoint": None}
    write_test_results(out, model, prepared, run={
        "seed": spec.seed, "protocol": spec.protocol.name, "overrides": list(job.overrides),
        "trained": trained, "resumed": bool(job.resume),
        "data": {"name": job.data_name, "table": str(prepared.table_path)},
        **tested, "optimized_metric": {job.optimized_metric: metric},
        "test_set": datamodule.test_set, "balancing": datamodule.describe(),
        "fast_path": spec.fast_path, "timings": timings, "wall_time_s": time.time() - started})
    if best:
        record_tested_checkpoint(out, tested)
    log_hparams(trainer, spec, model.test_results, metric)
    log.info("test: %s; results in %s", side_by_side(model.test_results), out / "metrics.json")
    return metric, trained


def fit(job: JobSpec, trainer: L.Trainer, model: CDRModule,
        datamodule: CDRDataModule) -> dict:
    """Train (from the run folder's last.ckpt under `resume=`); the fit's timings."""
    ckpt_path = None
    if job.resume:
        ckpt_path = last_checkpoint(job.output_dir)
        log.info("resuming from %s", ckpt_path or "the start (no last.ckpt yet)")
    clock = time.time()
    trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path)
    timings = {"fit_s": time.time() - clock}
    # epochs and samples trained in this process's fit (a resumed run: since the resume)
    timings["epochs"] = trainer.current_epoch - (epochs_done(ckpt_path) if ckpt_path else 0)
    timings["train_samples_per_epoch"] = len(datamodule.train_rows)
    timings["train_samples_per_s"] = (timings["epochs"] * len(datamodule.train_rows)
                                      / max(timings["fit_s"], 1e-9))
    return timings


def optimized_metric(job: JobSpec, trainer: L.Trainer, model: CDRModule,
                     datamodule: CDRDataModule, best: str | None) -> float:
    """The validation metric of the best checkpoint, for sweepers. The run's own trainer
    validates (under DDP every process takes part and the metric states are synchronised),
    its loggers set aside so the run's curves are not extended by this extra validation."""
    loggers, trainer.loggers = trainer.loggers, []
    try:
        results = trainer.validate(model, datamodule=datamodule, ckpt_path=best, verbose=False)
    finally:
        trainer.loggers = loggers
    value = results[0].get(job.optimized_metric) if results else None
    return float(value) if value is not None else float("nan")


def build_trainer(job: JobSpec) -> L.Trainer:
    callbacks = [instantiate(c) for c in job.callbacks.values() if c]
    loggers = [instantiate(c) for c in job.loggers.values() if c]
    # checkpoints through a temporary file and a rename (cdr.training.checkpoints)
    plugins = [*(job.trainer.get("plugins") or []), AtomicCheckpointIO()]
    trainer = instantiate(job.trainer, callbacks=callbacks, logger=loggers or False,
                          plugins=plugins)
    check_launch(trainer, in_multirun())
    return trainer


def best_checkpoint(trainer: L.Trainer) -> str | None:
    """The monitoring checkpoint callback's best.ckpt (the other one keeps last.ckpt)."""
    callback = next((c for c in trainer.checkpoint_callbacks if c.monitor),
                    trainer.checkpoint_callback)
    path = getattr(callback, "best_model_path", "") if callback else ""
    return path or None
