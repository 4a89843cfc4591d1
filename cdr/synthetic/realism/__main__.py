"""The realism report: the synthetic world beside real KITTI frames, statistic by statistic.

    python -m cdr.synthetic.realism --real KITTI_OBJECT_ROOT [--synthetic ROOT|PRESET]
        --out FOLDER [--cache DIR] [--workers N]

--synthetic is a synthetic root, or a preset of conf/data generated first when its root is
incomplete (cdr.synthetic.realism holds what is measured)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cdr import PROJECT_ROOT
from cdr.errors import one_line_errors
from cdr.synthetic.dataset import ensure_dataset
from cdr.synthetic.presets import load_data_preset
from cdr.synthetic.realism.report import realism_report


def _synthetic_root(arg: str, cache_dir: Path | None, num_workers: int) -> Path:
    """A synthetic root folder as given, or a preset's root (generated when incomplete)."""
    path = Path(arg)
    if path.is_dir():
        return path
    data = load_data_preset(arg, cache_dir)
    root = Path(data.root)
    ensure_dataset(root, data.synthetic, num_workers)
    return root


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cdr.synthetic.realism",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--real", required=True, help="a KITTI object root (holds training/)")
    parser.add_argument("--synthetic", default="synthetic_demo",
                        help="a synthetic root, or a preset of conf/data (generated when "
                        "incomplete; default synthetic_demo)")
    parser.add_argument("--out", required=True, help="folder for realism.json, .md, crops.png")
    parser.add_argument("--cache", help="folder of prepared tables (default: cache/ of the "
                        "checkout)")
    parser.add_argument("--workers", type=int, default=0, help="worker processes")
    args = parser.parse_args(argv)
    with one_line_errors():
        cache = Path(args.cache) if args.cache else None
        synthetic = _synthetic_root(args.synthetic, cache, args.workers)
        realism_report(Path(args.real), synthetic, Path(args.out),
                       cache or PROJECT_ROOT / "cache", args.workers)
        print(f"realism report: {Path(args.out) / 'realism.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
