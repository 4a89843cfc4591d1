"""A sweep's tables: sweep_results.csv and sweep_results.md (with the paired comparison and
the jobs that did not finish), and learning_curve.md."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from cdr.experiment.plots import BASELINE, CurvePoint, Series
from cdr.experiment.sweep.aggregate import BIN_NAMES, PRIOR_ROWS, Breakdown
from cdr.experiment.sweep.jobs import Job
from cdr.io import atomic_write_text


def _cell(series: Series, value: tuple[float, float]) -> str:
    """mean ± spread (the baseline, one set of numbers: the mean alone); empty for NaN."""
    mean, spread = value
    if not np.isfinite(mean):
        return ""
    return f"{mean:.3f}" if series.name == BASELINE else f"{mean:.3f} ± {spread:.3f}"


def _category_cell(series: Series, category: str) -> str:
    return _cell(series, (series.mean.get(category, np.nan),
                          series.spread.get(category, np.nan)))


def _results_rows(first: dict, by_class: Breakdown, by_bin: Breakdown
                 ) -> tuple[list[str], list[list]]:
    """Header and rows: the series (mean ± sample std over seeds), the baseline, the priors
    (mean ± std over every job) and the test-object counts of `first` (every job's test
    set); columns: weighted and unweighted MAE, per class, per bin."""
    classes = by_class.categories
    header = (["series", "runs", "mae_weighted", "mae_unweighted"]
              + [f"mae/{c}" for c in classes] + [f"mae_bin/{b}" for b in BIN_NAMES])
    pairs = list(zip(by_class.series, by_bin.series))
    if by_class.baseline is not None:
        pairs.append((by_class.baseline, by_bin.baseline))
    pairs += [(by_class.priors[key], by_bin.priors[key]) for key in PRIOR_ROWS
              if key in by_class.priors]
    rows = []
    for cs, bs in pairs:
        name = (f"{BASELINE} (on its {first['baseline']['n']} objects)" if cs.name == BASELINE
                else cs.name)
        rows.append([name, cs.n_runs, _cell(cs, cs.weighted), _cell(cs, cs.unweighted)]
                    + [_category_cell(cs, c) for c in classes]
                    + [_category_cell(bs, b) for b in BIN_NAMES])
    rows.append(["count (test objects)", "", first["n"], ""]
                + [first["per_class"][c]["count"] for c in classes]
                + [first["per_bin"][b]["count"] for b in BIN_NAMES])
    return header, rows


def _paired_lines(paired: dict[str, dict]) -> list[str]:
    if not paired:
        return []
    lines = ["", "Paired across seeds: series − the first series, seed by seed (mean ± "
             "sample std of the differences; lower: seeds on which the series' MAE is "
             "lower).", "", "| series | against | seeds | Δ weighted | lower | Δ unweighted "
             "| lower |", "|---|---|---|---|---|---|---|"]
    return lines + [f"| {name} | {p['against']} | {p['seeds']} | {p['weighted'][0]:+.3f} ± "
                    f"{p['weighted'][1]:.3f} | {p['weighted_lower']} | "
                    f"{p['unweighted'][0]:+.3f} ± {p['unweighted'][1]:.3f} | "
                    f"{p['unweighted_lower']} |" for name, p in paired.items()]


def _failed_lines(failed: list[Job]) -> list[str]:
    if not failed:
        return []
    lines = ["", f"{len(failed)} job(s) did not finish:"]
    return lines + [f"- {j.folder.name} ({', '.join(f'{k}={v}' for k, v in j.overrides.items())}"
                    f"): {j.status}{': ' + j.error if j.error else ''}" for j in failed]


def write_results(folder: Path, first: dict, by_class: Breakdown, by_bin: Breakdown,
                  paired: dict[str, dict], failed: list[Job]) -> None:
    """sweep_results.csv (the table) and sweep_results.md (the table, the paired comparison
    and the jobs that did not finish)."""
    header, rows = _results_rows(first, by_class, by_bin)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows([header, *rows])
    atomic_write_text(folder / "sweep_results.csv", buf.getvalue())
    md = ["MAE in metres: mean ± sample standard deviation (ddof = 1) over the runs of each "
          "series (seeds).", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
    md += _paired_lines(paired) + _failed_lines(failed)
    atomic_write_text(folder / "sweep_results.md", "\n".join(md) + "\n")


def write_curve_table(folder: Path, points: list[CurvePoint], references: list[Series | None]
                      ) -> None:
    """learning_curve.md: a row per size (points sorted by size), then the references."""
    md = ["MAE in metres against the training objects: mean ± sample std (ddof = 1) over the "
          "runs (seeds) of each size.", "",
          "| training objects | runs | mae_weighted | mae_unweighted |", "|---|---|---|---|"]
    md += [f"| {p.objects:.0f} | {p.n_runs} | {p.weighted[0]:.3f} ± {p.weighted[1]:.3f} | "
           f"{p.unweighted[0]:.3f} ± {p.unweighted[1]:.3f} |" for p in points]
    md += [f"| {ref.name} | | {ref.weighted[0]:.3f} | {ref.unweighted[0]:.3f} |"
           for ref in references if ref is not None]
    atomic_write_text(folder / "learning_curve.md", "\n".join(md) + "\n")
