"""What the entry points run (the experiment wing, cdr/experiment/, is the only code that
knows Hydra; this module is its orchestration).

`run(cfg)` is one training job: prepare the data when its cache is missing, set the
DataModule up (balancing, class weights), build the model with those weights, fit, test the
best checkpoint, write the results, return the validation metric a sweeper optimises."""

from __future__ import annotations

import json
import logging
import math
import os
import time
import traceback
from pathlib import Path

import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import instantiate
from lightning.pytorch.loggers import TensorBoardLogger
from omegaconf import DictConfig, OmegaConf, open_dict

from cdr.classes import NUM_CLASSES
from cdr.data.crops import CropSpec
from cdr.data.prepare import Prepared, prepare
from cdr.errors import ConfigError, DataError, machine_error
from cdr.experiment.config import (
    DataSettings,
    RunSpec,
    check_job_overrides,
    number,
    resume_overrides,
)
from cdr.experiment.distributed import check_launch, is_global_zero
from cdr.experiment.results import (
    comparison_table,
    git_commit,
    metrics_by_split,
    package_versions,
    write_results,
)
from cdr.experiment.reuse import finished_job, record_finished, reuse_results
from cdr.io import atomic_write_json
from cdr.method.metrics import scalars
from cdr.training.checkpoints import AtomicCheckpointIO, checkpoint_record, resolve_checkpoint
from cdr.training.datamodule import CDRDataModule
from cdr.training.features import FeatureStore, feature_store
from cdr.training.module import CDRModule, load_module, read_checkpoint

log = logging.getLogger(__name__)


def prepare_data(settings: DataSettings | DictConfig, crop: CropSpec | None = None) -> Prepared:
    """Generate the synthetic data when the preset asks for it and it is incomplete, then
    build (or reuse) the object table and the crop cache. Takes the settings, or a config
    (prepare.py, eval.py: then `crop`, if given, replaces the config's crop settings)."""
    if not isinstance(settings, DataSettings):
        settings = DataSettings.from_config(settings, crop)
    if settings.synthetic:
        from cdr.synthetic import ensure_dataset

        ensure_dataset(Path(settings.data.root), settings.synthetic, settings.data.num_workers)
    return prepare(settings.data, settings.crop)


def features(spec: RunSpec, prepared: Prepared, net) -> FeatureStore:
    """The fast path's feature store of this job (built once, then loaded)."""
    return feature_store(prepared, net, views=spec.aug_views,
                         augment=spec.datamodule["augment"], seed=spec.features_seed)


def prepare_caches(cfg: DictConfig) -> None:
    """Every cache a job of this config reads: the prepared data and, on the fast path, the
    feature store (its key does not depend on the class weights: uniform ones here)."""
    spec = RunSpec.from_config(cfg)
    prepared = prepare_data(spec.prepare)
    if spec.fast_path:
        # seeded as train() seeds before it builds the model: a random-init backbone gets the
        # same weights, so the job finds this store under its key
        L.seed_everything(spec.module["seed"], workers=True, verbose=False)
        features(spec, prepared, CDRModule(**spec.module_kwargs([1.0] * NUM_CLASSES)).net)


def in_multirun() -> bool:
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def overrides(cfg: DictConfig | None = None) -> list[str]:
    """The job's command-line overrides; a resumed run's (`resume=`) are those it was started
    with, as its folder saved them."""
    if cfg is not None and cfg.get("resume"):
        saved = Path(cfg.resume) / ".hydra" / "overrides.yaml"
        return [str(o) for o in OmegaConf.load(saved)] if saved.is_file() else []
    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []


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
    if cfg.get("reuse_finished") and (source := finished_job(cfg)) is not None:
        write_run_json(out, cfg)
        return reuse_results(cfg, source, out)
    try:
        return train(cfg)
    except Exception as err:
        # the machine's faults (a full disk, a read-only folder) stop a sweep too: the next
        # jobs would meet them as well
        if not is_global_zero() or machine_error(err):
            raise
        atomic_write_json(out / "failed.json", {
            "error": " ".join(f"{type(err).__name__}: {err}".split()),
            "overrides": overrides(cfg), "traceback": traceback.format_exc()})
        if not in_multirun():
            raise
        log.error("job failed: %s (details in %s)", err, out / "failed.json")
        return float("nan")


def resumed_config(cfg: DictConfig) -> DictConfig:
    """`resume=<run folder>`: that run's own config, continued in its folder (Hydra writes
    into it too, without replacing its .hydra/: conf/hydra/default.yaml). Of the other
    overrides, those that change how it goes on are applied (RESUME_SAFE); any other stops
    it with one line (`resume_overrides`)."""
    if not cfg.get("resume"):
        return cfg
    folder = Path(cfg.resume).resolve()
    saved_path = folder / ".hydra" / "config.yaml"
    if not saved_path.is_file():
        raise ConfigError(f"resume: {folder} is not a run folder (no .hydra/config.yaml)")
    applied = resume_overrides(list(HydraConfig.get().overrides.task)
                               if HydraConfig.initialized() else [])
    saved = OmegaConf.load(saved_path)
    with open_dict(saved):
        saved.paths.output_dir = str(folder)
        saved.resume = str(folder)
        saved.resume_overrides = [f"{key}={value}" for key, value in applied.items()]
        for key, value in applied.items():
            OmegaConf.update(saved, key, value)
        if "hydra" in cfg:
            saved.hydra = cfg.hydra
    return saved


def train(cfg: DictConfig) -> float:
    spec = RunSpec.from_config(cfg)
    out = Path(cfg.paths.output_dir)
    seed = spec.module["seed"]
    if spec.threads:
        torch.set_num_threads(spec.threads)
        # Lightning's DDP launch sets torch's threads from OMP_NUM_THREADS (else from the
        # cores per process): keep this setting, in the processes it starts too
        os.environ["OMP_NUM_THREADS"] = str(spec.threads)
    L.seed_everything(seed, workers=True, verbose=False)
    started = time.time()
    # under DDP every process runs this job; global rank 0 writes its files (checkpoints and
    # logs are Lightning's, written by rank 0 too)
    writer = is_global_zero()
    if writer:
        write_run_json(out, cfg)
    # under DDP, rank 0 prepares before trainer.fit starts the other processes (or, in a
    # multirun, PrepareBeforeFanOut did before the jobs): they find the caches built
    timings = {}
    clock = time.time()
    prepared = prepare_data(spec.prepare)
    timings["prepare_s"] = time.time() - clock
    datamodule = CDRDataModule(prepared, spec.protocol, spec.sampling, **spec.datamodule,
                               output_dir=out if writer else None)
    datamodule.setup("fit")  # balancing and class weights, before the model is built
    if cfg.test and not len(datamodule.test_rows):
        raise ConfigError(f"data: {prepared.table_path} has no test objects "
                          f"({datamodule.test_set['source']}); set data.splits.test, or "
                          "test=false")
    L.seed_everything(seed, workers=True, verbose=False)
    model = CDRModule(**spec.module_kwargs(datamodule.class_weights, datamodule.camera(),
                                           datamodule.prior_heights()))
    if spec.fast_path:
        clock = time.time()
        store = datamodule.features = features(spec, prepared, model.net)
        timings["feature_store_s"] = time.time() - clock
        timings["feature_store"] = {"path": str(store.path), "built": store.built,
                                    "bytes": store.nbytes()}
    trainer = build_trainer(cfg)
    timings.update(fit(cfg, trainer, model, datamodule))
    # e.g. trainer.limit_train_batches=0: the metrics of a model that never took a step are
    # marked, and sweeps leave them out of their figures
    trained = trainer.global_step > 0
    if not trained:
        log.warning("no training step was taken: the results are marked \"trained\": false")
    best = best_checkpoint(trainer)
    if best is None:
        log.warning("no best checkpoint (e.g. a fast dev run): testing the current weights")
    metric = optimized_metric(cfg, trainer, model, datamodule, best)
    if cfg.test:
        trainer.test(model, datamodule=datamodule, ckpt_path=best, verbose=False)
        if not is_global_zero():
            return metric
        tested = checkpoint_record(best) if best else {"checkpoint": None}
        write_test_results(out, model, prepared, run={
            "seed": seed, "protocol": cfg.protocol.name, "overrides": overrides(cfg),
            "trained": trained, "resumed": bool(cfg.get("resume")),
            "data": {"name": cfg.data.name, "table": str(prepared.table_path)},
            **tested, "optimized_metric": {cfg.optimized_metric: metric},
            "test_set": datamodule.test_set, "balancing": datamodule.describe(),
            "fast_path": bool(cfg.fast_path),
            "timings": timings, "wall_time_s": time.time() - started})
        if best:
            record_tested_checkpoint(out, tested)
        if trained:
            record_finished(cfg, out)
        log_hparams(trainer, cfg, model.test_results, metric)
        log.info("test: %s; results in %s", side_by_side(model.test_results),
                 out / "metrics.json")
    return metric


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


def fit(cfg: DictConfig, trainer: L.Trainer, model: CDRModule,
        datamodule: CDRDataModule) -> dict:
    """Train (from the run folder's last.ckpt under `resume=`); the fit's timings."""
    ckpt_path = None
    if cfg.get("resume"):
        last = Path(cfg.paths.output_dir) / "checkpoints" / "last.ckpt"
        ckpt_path = str(last) if last.is_file() else None
        if ckpt_path:
            try:
                read_checkpoint(last)
            except DataError as err:
                raise DataError(last, f"{err.problem}; move it away to train this run again "
                                "from its start", err.reason) from None
        log.info("resuming from %s", ckpt_path or "the start (no last.ckpt yet)")
    clock = time.time()
    trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path)
    timings = {"fit_s": time.time() - clock}
    # epochs and samples trained in this process's fit (a resumed run: since the resume)
    timings["epochs"] = trainer.current_epoch - (_epoch_of(ckpt_path) if ckpt_path else 0)
    timings["train_samples_per_epoch"] = len(datamodule.train_rows)
    timings["train_samples_per_s"] = (timings["epochs"] * len(datamodule.train_rows)
                                      / max(timings["fit_s"], 1e-9))
    return timings


def write_run_json(out: Path, cfg: DictConfig) -> None:
    """run.json: the code and packages a run was started with, and its overrides; a resumed
    run keeps them and adds the code and packages of each resume."""
    code = {"git_commit": git_commit(), "packages": package_versions()}
    previous = out / "run.json"
    if cfg.get("resume") and previous.is_file():
        info = json.loads(previous.read_text())
        info["resumes"] = [*info.get("resumes", []),
                           {**code, "overrides": list(cfg.get("resume_overrides") or [])}]
    else:
        info = {**code, "overrides": overrides(cfg)}
    atomic_write_json(previous, info)


def record_tested_checkpoint(out: Path, tested: dict) -> None:
    """run.json names the checkpoint metrics.json was computed from (`checkpoint_record`),
    as metrics.json does."""
    info = json.loads((out / "run.json").read_text())
    atomic_write_json(out / "run.json", {**info, "tested": tested})


def write_test_results(out: Path, model: CDRModule, prepared: Prepared, run: dict) -> None:
    """metrics.json (all test objects, and per source split of the table) and
    predictions.csv of the model's last test."""
    splits = prepared.load_table()["split"]
    write_results(out, model.test_results, model.test_predictions, by_split=metrics_by_split(
        model.test_predictions, splits, model.with_sigma), run=run)


def _epoch_of(ckpt_path: str) -> int:
    """Epochs completed when a checkpoint was written."""
    return int(read_checkpoint(ckpt_path)["epoch"]) + 1


def optimized_metric(cfg: DictConfig, trainer: L.Trainer, model: CDRModule,
                     datamodule: CDRDataModule, best: str | None) -> float:
    """The validation metric of the best checkpoint, for sweepers. The run's own trainer
    validates (under DDP every process takes part and the metric states are synchronised),
    its loggers set aside so the run's curves are not extended by this extra validation."""
    loggers, trainer.loggers = trainer.loggers, []
    try:
        results = trainer.validate(model, datamodule=datamodule, ckpt_path=best, verbose=False)
    finally:
        trainer.loggers = loggers
    value = results[0].get(cfg.optimized_metric) if results else None
    return float(value) if value is not None else float("nan")


def build_trainer(cfg: DictConfig) -> L.Trainer:
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c]
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values() if c]
    # checkpoints through a temporary file and a rename (cdr.training.checkpoints)
    plugins = [*(cfg.trainer.get("plugins") or []), AtomicCheckpointIO()]
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False,
                          plugins=plugins)
    check_launch(trainer, in_multirun())
    return trainer


def best_checkpoint(trainer: L.Trainer) -> str | None:
    """The monitoring checkpoint callback's best.ckpt (the other one keeps last.ckpt)."""
    callback = next((c for c in trainer.checkpoint_callbacks if c.monitor),
                    trainer.checkpoint_callback)
    path = getattr(callback, "best_model_path", "") if callback else ""
    return path or None


def log_hparams(trainer: L.Trainer, cfg: DictConfig, results: dict, metric: float) -> None:
    """The run's settings beside its final metrics (TensorBoard's HPARAMS tab)."""
    params = {"seed": cfg.seed, "protocol": cfg.protocol.name, "sampling": cfg.sampling.strategy,
              "loss": cfg.loss.name, "decoder": cfg.decoder.name, "cfactor": cfg.cfactor,
              "beta": cfg.beta, "backbone": cfg.backbone.name, "lr": cfg.model.lr,
              "batch_size": cfg.datamodule.batch_size, "fast_path": cfg.fast_path,
              "data": cfg.data.name}
    metrics = {f"hp/{k.replace('/', '_')}": v for k, v in scalars(results, "test").items()
               if k.count("/") == 1}
    if math.isfinite(metric):
        metrics[f"hp/{cfg.optimized_metric.replace('/', '_')}"] = metric
    for logger in trainer.loggers:
        if isinstance(logger, TensorBoardLogger):
            logger.log_hyperparams(params, metrics=metrics)
        else:
            logger.log_hyperparams(params)


def checkpoint_path(ckpt: str | Path) -> Path:
    """A checkpoint file, or a run folder's best (else last) checkpoint; a bad `ckpt=` is a
    config error."""
    try:
        return resolve_checkpoint(ckpt)
    except DataError as err:
        raise ConfigError(f"ckpt: {err}") from None


def evaluate(cfg: DictConfig) -> dict:
    """Test a trained model on a prepared data set (its crops made with the checkpoint's crop
    settings): metrics.json and predictions.csv in the output folder."""
    check_job_overrides(cfg)
    out = Path(cfg.paths.output_dir)
    ckpt = checkpoint_path(cfg.ckpt)
    try:
        model = load_module(ckpt, map_location="cpu")
    except DataError as err:
        raise ConfigError(f"ckpt: {err}") from None
    crop = CropSpec.from_dict(model.hparams.crop)
    prepared = prepare_data(cfg, crop)
    splits = {"test": ("test",), "pool": ("pool",), "all": ("pool", "test")}.get(cfg.split)
    if splits is None:
        raise ConfigError(f"split: test, pool or all, got {cfg.split!r}")
    datamodule = CDRDataModule.for_evaluation(
        prepared, splits, number(cfg.batch_size, "batch_size", int),
        with_crops=bool(model.hparams.get("image_features", True)))
    datamodule.setup("test")
    if not len(datamodule.test_rows):
        raise ConfigError(f"split: {prepared.table_path} has no {cfg.split} objects")
    trainer = L.Trainer(accelerator=cfg.accelerator, devices=1, logger=False,
                        enable_checkpointing=False, default_root_dir=str(out))
    trainer.test(model, datamodule=datamodule, verbose=False)
    write_test_results(out, model, prepared, run={
        **checkpoint_record(ckpt),
        "data": {"name": cfg.data.name, "table": str(prepared.table_path)},
        "split": cfg.split, "test_set": datamodule.test_set, "overrides": overrides(cfg)})
    log.info("%s; results in %s\n%s", side_by_side(model.test_results), out / "metrics.json",
             comparison_table(model.test_results))
    return model.test_results
