"""The learning curve of a sweep over sampling.train_objects alone: one point per requested
size, and the pinhole prior it is drawn against."""

from __future__ import annotations

import numpy as np

from cdr.experiment.plots import CurvePoint, Series
from cdr.experiment.sweep.aggregate import PRIOR_ROWS, mean_spread, runs_series
from cdr.experiment.sweep.jobs import Job

#: the override a learning curve sweeps
TRAIN_OBJECTS_KEY = "sampling.train_objects"


def learning_curve(jobs_by_series: dict[str, list[Job]]
                   ) -> tuple[list[CurvePoint], Series | None]:
    """The points, by size, at the mean number of training objects each series' runs had (a
    value of null: all of the train split), and the prior of the largest training set (its
    heights are fitted on each run's training objects), None without one."""
    sizes = {name: float(np.mean([j.run["balancing"]["train_objects"] for j in js]))
             for name, js in jobs_by_series.items() if js}
    points = [CurvePoint(sizes[name],
                         mean_spread([j.metrics["mae_weighted"] for j in jobs_by_series[name]]),
                         mean_spread([j.metrics["mae_unweighted"] for j in jobs_by_series[name]]),
                         len(jobs_by_series[name]), _size_label(name, sizes[name]))
              for name in sizes]
    largest = jobs_by_series[max(sizes, key=sizes.get)]
    prior_runs = [j.metrics["prior"] for j in largest if j.metrics.get("prior", {}).get("n")]
    prior = runs_series(PRIOR_ROWS["prior"], prior_runs, "class") if prior_runs else None
    return sorted(points, key=lambda p: p.objects), prior


def _size_label(series: str, objects: float) -> str:
    """The x-axis label of a learning-curve point: the requested size of its series
    ("sampling.train_objects=3000" -> "3000"), "all (<objects>)" for null."""
    value = series.split("=", 1)[-1]
    if value in ("null", "None", "-"):
        return f"all ({objects:.0f})"
    try:
        return f"{int(float(value))}"
    except ValueError:
        return value
