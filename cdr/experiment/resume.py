"""`resume=<run folder>`: a killed run continued in its own folder, with its own config."""

from __future__ import annotations

from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf, open_dict

from cdr.errors import ConfigError, DataError
from cdr.experiment.checks import resume_overrides
from cdr.models.checkpoint import read_checkpoint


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


def last_checkpoint(output_dir: Path) -> str | None:
    """The resumed run's checkpoints/last.ckpt (None: it had not written one yet), checked
    to be whole before Lightning continues from it."""
    last = output_dir / "checkpoints" / "last.ckpt"
    if not last.is_file():
        return None
    try:
        read_checkpoint(last)
    except DataError as err:
        raise DataError(last, f"{err.problem}; move it away to train this run again from its "
                        "start", err.reason) from None
    return str(last)


def epochs_done(ckpt_path: str) -> int:
    """Epochs completed when a checkpoint was written."""
    return int(read_checkpoint(ckpt_path)["epoch"]) + 1
