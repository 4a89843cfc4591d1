"""Generate a synthetic data set from a preset of conf/data:

    python -m cdr.synthetic synthetic_demo [--root DIR] [--workers N]

The preset is composed by Hydra's compose API from conf/ (the same composition as
`python prepare.py data=<preset>`, which also generates a missing data set); its `root`
resolves against conf/paths/default.yaml unless --root is given."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cdr.errors import ConfigError, one_line_errors
from cdr.synthetic.dataset import ensure_dataset
from cdr.synthetic.presets import load_data_preset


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
