"""The sim-to-real summary of `make sim2real`: models trained on synthetic data, each tested on
real frames, beside the pinhole priors.

    python -m cdr.experiment.sim2real logs/sim2real/<time>

Reads `<folder>/seed*/real/metrics.json` (eval.py's results on the real frames) and writes
`<folder>/summary.md`: per seed and as mean ± sd over seeds, the model's weighted and
unweighted MAE beside the prior with the training split's heights and with KITTI's, then the
per-class and per-bin MAE averaged over seeds."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from cdr.errors import ConfigError, DataError, one_line_errors
from cdr.io import atomic_write_text

#: metrics.json key -> column heading
SERIES = {"cdr": "CDR", "prior": "prior, training heights", "prior_kitti": "prior, KITTI heights"}


def _series(metrics: dict, key: str) -> dict:
    return metrics if key == "cdr" else metrics[key]


def _cell(values: list) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return ""
    return f"{np.mean(values):.2f} ± {np.std(values, ddof=1):.2f}" if len(values) > 1 \
        else f"{values[0]:.2f}"


def summarise(folder: str | Path) -> str:
    """The summary table (markdown) of the seeds' real-frame results in `folder`."""
    folder = Path(folder)
    runs = {p.parents[1].name: json.loads(p.read_text())["metrics"]
            for p in sorted(folder.glob("seed*/real/metrics.json"))}
    if not runs:
        raise DataError(folder, "no seed*/real/metrics.json (run `make sim2real` first)")
    first = next(iter(runs.values()))
    lines = [f"# Sim-to-real: {len(runs)} models trained on synthetic data, tested on "
             f"{first['n']} real objects", "",
             "MAE in metres; weighted = over all objects, unweighted = mean of the classes' "
             "MAEs; mean ± sd over seeds.", "",
             "| seed | " + " | ".join(f"{SERIES[k]} weighted" for k in SERIES) +
             " | CDR unweighted |", "|" + "---|" * (len(SERIES) + 2)]
    for seed, m in runs.items():
        lines.append(f"| {seed} | " + " | ".join(
            f"{_series(m, k)['mae_weighted']:.2f}" for k in SERIES) +
            f" | {m['mae_unweighted']:.2f} |")
    lines.append("| mean | " + " | ".join(_cell([_series(m, k)["mae_weighted"]
                                                   for m in runs.values()]) for k in SERIES) +
                 " | " + _cell([m["mae_unweighted"] for m in runs.values()]) + " |")
    for group in ("per_class", "per_bin"):
        lines += ["", f"| {group.replace('_', ' ')} | n | " + " | ".join(SERIES.values()) + " |",
                  "|" + "---|" * (len(SERIES) + 2)]
        for name, part in first[group].items():
            if not part.get("count"):
                continue
            cells = [_cell([_series(m, k)[group].get(name, {}).get("mae")
                            for m in runs.values()]) for k in SERIES]
            lines.append(f"| {name} | {part['count']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    with one_line_errors():
        if len(args) != 1:
            raise ConfigError("usage: python -m cdr.experiment.sim2real <folder of make sim2real>")
        text = summarise(args[0])
        atomic_write_text(Path(args[0]) / "summary.md", text)
        print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
