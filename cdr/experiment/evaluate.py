"""`eval.py`'s job: a trained model tested on a prepared data set, its crops made with the
checkpoint's crop settings."""

from __future__ import annotations

import logging
from pathlib import Path

import lightning as L
from omegaconf import DictConfig

from cdr.data.crops import CropSpec
from cdr.errors import ConfigError, DataError
from cdr.experiment.checks import check_job_overrides
from cdr.experiment.records import side_by_side, write_test_results
from cdr.experiment.results import comparison_table
from cdr.experiment.run import prepare_data
from cdr.experiment.specs import EVAL_SPLITS, EvalSpec
from cdr.models.checkpoint import checkpoint_record, resolve_checkpoint
from cdr.training.datamodule import CDRDataModule
from cdr.training.module import load_module

log = logging.getLogger(__name__)


def checkpoint_path(ckpt: str | Path) -> Path:
    """A checkpoint file, or a run folder's best (else last) checkpoint; a bad `ckpt=` is a
    config error."""
    try:
        return resolve_checkpoint(ckpt)
    except DataError as err:
        raise ConfigError(f"ckpt: {err}") from None


def evaluate(cfg: DictConfig) -> dict:
    """Test a trained model on a prepared data set: metrics.json and predictions.csv in the
    output folder."""
    check_job_overrides(cfg)
    spec = EvalSpec.from_config(cfg)
    ckpt = checkpoint_path(spec.ckpt)
    try:
        model = load_module(ckpt, map_location="cpu")
    except DataError as err:
        raise ConfigError(f"ckpt: {err}") from None
    prepared = prepare_data(spec.data_settings(CropSpec.from_dict(model.hparams.crop)))
    datamodule = CDRDataModule.for_evaluation(
        prepared, EVAL_SPLITS[spec.split], spec.batch_size,
        with_crops=bool(model.hparams.get("image_features", True)))
    datamodule.setup("test")
    if not len(datamodule.test_rows):
        raise ConfigError(f"split: {prepared.table_path} has no {spec.split} objects")
    trainer = L.Trainer(accelerator=spec.accelerator, devices=1, logger=False,
                        enable_checkpointing=False, default_root_dir=str(spec.output_dir))
    trainer.test(model, datamodule=datamodule, verbose=False)
    write_test_results(spec.output_dir, model, prepared, run={
        **checkpoint_record(ckpt),
        "data": {"name": spec.data.name, "table": str(prepared.table_path)},
        "split": spec.split, "test_set": datamodule.test_set,
        "overrides": list(spec.overrides)})
    log.info("%s; results in %s\n%s", side_by_side(model.test_results),
             spec.output_dir / "metrics.json", comparison_table(model.test_results))
    return model.test_results
