"""The data presets of conf/data, composed by Hydra's compose API (the same composition as
`python prepare.py data=<preset>`): what the simulator's command line
(`python -m cdr.synthetic <preset>`) and the realism report generate from."""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.errors import MissingConfigException
from omegaconf import DictConfig

from cdr import PROJECT_ROOT
from cdr.errors import ConfigError

CONF = PROJECT_ROOT / "conf"


def load_data_preset(name: str, cache_dir: str | Path | None = None) -> DictConfig:
    """The composed `data` node of preset `name`, its paths resolved against the checkout
    (its caches under `cache_dir` when given)."""
    overrides = [f"data={name}", f"paths.root_dir={PROJECT_ROOT}"]
    if cache_dir is not None:
        overrides.append(f"paths.cache_dir={cache_dir}")
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        try:
            cfg = compose(config_name="prepare", overrides=overrides)
        except MissingConfigException:
            presets = sorted(p.stem for p in (CONF / "data").glob("*.yaml"))
            raise ConfigError(f"data preset {name!r}: no {CONF / 'data' / name}.yaml "
                              f"(presets: {', '.join(presets)})") from None
    return cfg.data
