"""Means and spreads over a sweep's runs: one Series per swept setting and reference, per
class or per distance bin."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cdr.classes import CLASS_NAMES
from cdr.experiment.plots import BASELINE, PRIOR, Series
from cdr.method.metrics import BINS, bin_name

BIN_NAMES = [bin_name(lo, hi) for lo, hi in BINS]
#: the categories of each breakdown of the MAE, and the metrics.json key that holds them
CATEGORIES = {"class": (CLASS_NAMES, "per_class"), "bin": (BIN_NAMES, "per_bin")}
#: table names of the priors' rows (metrics.json keys prior, prior_kitti)
PRIOR_ROWS = {"prior": f"{PRIOR} (training heights)", "prior_kitti": f"{PRIOR} (KITTI heights)"}


def mean_spread(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof = 1; 0 for one value) of the finite values;
    NaN for none."""
    values = [v for v in values if v is not None and np.isfinite(v)]
    if not values:
        return float("nan"), float("nan")
    return float(np.mean(values)), float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def runs_series(name: str, runs: list[dict], kind: str) -> Series:
    """kind "class" or "bin": per-category mean/spread over the runs' metrics."""
    categories, source = CATEGORIES[kind]
    mean, spread = {}, {}
    for cat in categories:
        values = [r[source][cat]["mae"] for r in runs if cat in r.get(source, {})
                  and r[source][cat]["mae"] is not None]
        if values:
            mean[cat], spread[cat] = mean_spread(values)
    return Series(name, mean, spread, mean_spread([r["mae_weighted"] for r in runs]),
                  mean_spread([r["mae_unweighted"] for r in runs]), len(runs))


@dataclass
class Breakdown:
    """One breakdown of the MAE (per class or per distance bin) of a sweep: what its figure
    draws and its table lists."""
    kind: str
    #: one per swept setting with finished runs
    series: list[Series]
    #: the Monodepth2 baseline (the same for every job: the first job's), None without one
    baseline: Series | None
    #: the pinhole priors by metrics.json key, over every job (their heights are per run)
    priors: dict[str, Series]
    #: the categories some series has a value for, in table order
    categories: list[str]
    #: {series name: {category: value}} of the bars the figure drew
    drawn: dict[str, dict[str, float]] = field(default_factory=dict)


def breakdown(kind: str, runs_by_series: dict[str, list[dict]], finished: list[dict]
              ) -> Breakdown:
    """The Breakdown of kind "class" or "bin" of the finished runs (metrics.json "metrics"),
    grouped by series; `finished` holds every finished run in job order."""
    first = finished[0]  # the test set and the baseline are the same for every job
    series = [runs_series(name, runs, kind) for name, runs in runs_by_series.items() if runs]
    baseline = (runs_series(BASELINE, [first["baseline"]], kind)
                if first["baseline"].get("n") else None)
    priors = {key: runs_series(name, runs, kind) for key, name in PRIOR_ROWS.items()
              if (runs := [m[key] for m in finished if m.get(key, {}).get("n")])}
    present = [c for c in CATEGORIES[kind][0] if any(c in s.mean for s in series)]
    return Breakdown(kind, series, baseline, priors, present)
