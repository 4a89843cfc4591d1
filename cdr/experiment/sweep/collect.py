"""A sweep folder's analysis from the jobs that finished: figures, tables, the paired
comparison, the learning curve and sweep_summary.json."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from cdr.experiment.plots import CurvePoint, Series
from cdr.experiment.sweep.aggregate import breakdown
from cdr.experiment.sweep.curve import TRAIN_OBJECTS_KEY, learning_curve
from cdr.experiment.sweep.figures import BAR_FIGURES, draw_breakdown, draw_learning_curve
from cdr.experiment.sweep.jobs import Job, finished_by_series, read_jobs, swept_keys
from cdr.experiment.sweep.paired import paired_comparison
from cdr.experiment.sweep.tables import write_curve_table, write_results
from cdr.io import atomic_write_json


@dataclass
class SweepSummary:
    folder: Path
    jobs: list[Job]
    #: the swept override keys (repeats excluded)
    keys: list[str]
    classwise: dict[str, dict[str, float]] = field(default_factory=dict)
    distancewise: dict[str, dict[str, float]] = field(default_factory=dict)
    series: list[Series] = field(default_factory=list)
    baseline: Series | None = None
    prior: Series | None = None
    figures: list[Path] = field(default_factory=list)
    #: {series: {"weighted"|"unweighted": (mean, std) of series − first, lower, seeds}}
    paired: dict[str, dict] = field(default_factory=dict)
    #: the learning curve's points (a sweep over sampling.train_objects)
    curve: list[CurvePoint] = field(default_factory=list)

    @property
    def failed(self) -> list[Job]:
        return [j for j in self.jobs if j.status != "finished"]


def collect(sweep_dir: str | Path) -> SweepSummary:
    """Figures, table and summary of a sweep folder from the jobs that finished."""
    sweep_dir = Path(sweep_dir)
    jobs = read_jobs(sweep_dir)
    keys = swept_keys(jobs)
    summary = SweepSummary(sweep_dir, jobs, keys)
    jobs_by_series = finished_by_series(jobs, keys)
    runs_by_series = {name: [job.metrics for job in js] for name, js in jobs_by_series.items()}
    finished = [job.metrics for job in jobs if job.metrics]
    if finished:
        breakdowns = {kind: breakdown(kind, runs_by_series, finished) for kind in BAR_FIGURES}
        for b in breakdowns.values():
            summary.figures.append(draw_breakdown(sweep_dir, b))
        by_class, by_bin = breakdowns["class"], breakdowns["bin"]
        summary.classwise, summary.distancewise = by_class.drawn, by_bin.drawn
        summary.series, summary.baseline = by_class.series, by_class.baseline
        summary.prior = by_class.priors.get("prior")
        summary.paired = paired_comparison(jobs_by_series)
        if keys == [TRAIN_OBJECTS_KEY]:
            summary.curve, prior = learning_curve(jobs_by_series)
            summary.figures.append(draw_learning_curve(sweep_dir, summary.curve,
                                                       summary.baseline, prior))
            write_curve_table(sweep_dir, summary.curve, [summary.baseline, prior])
        write_results(sweep_dir, finished[0], by_class, by_bin, summary.paired, summary.failed)
    atomic_write_json(sweep_dir / "sweep_summary.json", {
        "swept": keys, "figures": [str(p) for p in summary.figures],
        "jobs": [{"folder": str(j.folder), "overrides": j.overrides, "status": j.status,
                  "error": j.error} for j in jobs]})
    return summary
