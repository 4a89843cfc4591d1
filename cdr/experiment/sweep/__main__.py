"""The sweep analysis from the command line:

    python -m cdr.experiment.sweep collect SWEEP_FOLDER
    python -m cdr.experiment.sweep thumbnails FOLDER_OF_SWEEPS OUT

`collect` rebuilds a sweep folder's figures and tables from the jobs that finished (exit code
1 when some did not); `thumbnails` writes each sweep folder's figures side by side, scaled
down, as OUT/<sweep folder name>.png."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cdr.experiment.sweep as sweep
from cdr.experiment.sweep.collect import collect
from cdr.experiment.sweep.thumbnails import write_thumbnails


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cdr.experiment.sweep",
                                 description=sweep.__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="rebuild figures and table of a sweep folder")
    c.add_argument("folder", type=Path)
    t = sub.add_parser("thumbnails", help="each sweep folder's figures side by side, scaled "
                                          "down, as <out>/<sweep folder name>.png")
    t.add_argument("root", type=Path, help="a folder of sweep folders")
    t.add_argument("out", type=Path)
    args = ap.parse_args(argv)
    if args.command == "thumbnails":
        return write_thumbnails(args.root, args.out)
    summary = collect(args.folder)
    print(f"{len(summary.jobs)} jobs ({len(summary.failed)} not finished); figures: "
          + ", ".join(str(p) for p in summary.figures))
    return 1 if summary.failed else 0


if __name__ == "__main__":
    sys.exit(main())
