"""Generate a synthetic data set from a preset of conf/data:

    python -m cdr.synthetic synthetic_demo [--root DIR] [--workers N]

The preset is composed by Hydra's compose API from conf/ (the same composition as
`python prepare.py data=<preset>`, which also generates a missing data set); its `root`
resolves against conf/paths/default.yaml unless --root is given."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.errors import MissingConfigException
from omegaconf import DictConfig

from cdr import PROJECT_ROOT
from cdr.errors import ConfigError, one_line_errors
from cdr.synthetic.dataset import ensure_dataset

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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cdr.synthetic",
                                     description="Generate a synthetic KITTI-layout data set.")
    parser.add_argument("preset", help="a preset of conf/data: synthetic_tiny, synthetic_demo, "
                        "synthetic")
    parser.add_argument("--root", help="output folder (default: the preset's data.root)")
    parser.add_argument("--workers", type=int, help="worker processes (default: "
                        "data.num_workers)")
    args = parser.parse_args(argv)
    with one_line_errors():
        data = load_data_preset(args.preset)
        if not data.get("synthetic"):
            raise ConfigError(f"data preset {args.preset!r} has no synthetic block")
        root = Path(args.root) if args.root else Path(data.root)
        workers = args.workers if args.workers is not None else int(data.num_workers)
        ensure_dataset(root, data.synthetic, workers)
        print(f"synthetic data set: {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
