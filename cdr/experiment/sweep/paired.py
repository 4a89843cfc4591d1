"""The paired comparison of a sweep's series across seeds: each against the first, seed by
seed, so that the variation between seeds, which both series share, cancels."""

from __future__ import annotations

from cdr.experiment.sweep.aggregate import mean_spread
from cdr.experiment.sweep.jobs import Job


def paired_comparison(jobs_by_series: dict[str, list[Job]]) -> dict[str, dict]:
    """Each series against the first, seed by seed: the mean and sample std of the
    differences (series − first) of the weighted and the unweighted MAE, the seeds on which
    the series is lower, and the seeds both series have."""
    names = [n for n, js in jobs_by_series.items() if js]
    if len(names) < 2:
        return {}

    def by_seed(name):
        return {j.overrides.get("seed", j.run.get("seed")): j.metrics
                for j in jobs_by_series[name]}

    reference = by_seed(names[0])
    out = {}
    for name in names[1:]:
        other = by_seed(name)
        seeds = [s for s in reference if s in other]
        if not seeds:
            continue
        entry = {"against": names[0], "seeds": len(seeds)}
        for kind in ("weighted", "unweighted"):
            diffs = [other[s][f"mae_{kind}"] - reference[s][f"mae_{kind}"] for s in seeds]
            entry[kind] = mean_spread(diffs)
            entry[f"{kind}_lower"] = int(sum(d < 0 for d in diffs))
        out[name] = entry
    return out
