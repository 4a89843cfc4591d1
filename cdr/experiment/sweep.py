"""Sweeps that end in the paper's figures.

After `python train.py -m <axis>=a,b seed=0,1,2,3,4` the sweep folder gets:
- `classwise.png`: MAE per class for each swept value, bars = mean over seeds with the
  sample standard deviation (ddof = 1) as error bars, the Monodepth2 baseline and the pinhole
  prior (training-split heights, the mean over every job: its heights are fitted per run)
  alongside;
- `distancewise.png`: MAE per distance bin, same series;
  both with each series' weighted and unweighted MAE (mean ± std) in the top-left corner;
- `sweep_results.csv` / `sweep_results.md`: mean ± std over seeds, with counts, and rows for
  the baseline and both pinhole priors (training-split and KITTI heights);
- a paired comparison across seeds in `sweep_results.md`: each series against the first,
  the difference of the weighted and unweighted MAE seed by seed (mean ± std, and on how
  many seeds the series is lower);
- `learning_curve.png` / `learning_curve.md` when the sweep is over `sampling.train_objects`
  alone (experiment=learning_curve): MAE against the training objects, references flat;
- `sweep_summary.json`: the jobs, which failed and why;
- `tensorboard/`: both figures as TensorBoard images.

`SweepCallback` does this at the end of a multirun (jobs that failed are listed and the
process exits non-zero); `python -m cdr.experiment.sweep collect <sweep folder>` rebuilds it from
whatever finished."""

from __future__ import annotations

import argparse
import csv
import io
import json
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from cdr.classes import CLASS_NAMES
from cdr.experiment.plots import (
    BASELINE,
    PRIOR,
    CurvePoint,
    Series,
    bar_plot,
    curve_plot,
    sweep_thumbnail,
)
from cdr.io import atomic_path, atomic_write_json, atomic_write_text
from cdr.method.metrics import BINS, bin_name

log = logging.getLogger(__name__)

#: overrides that distinguish repeats, not settings
REPEAT_KEYS = ("seed",)
#: the override a learning curve sweeps
TRAIN_OBJECTS_KEY = "sampling.train_objects"
BIN_NAMES = [bin_name(lo, hi) for lo, hi in BINS]
#: table names of the priors' rows (metrics.json keys prior, prior_kitti)
PRIOR_ROWS = {"prior": f"{PRIOR} (training heights)", "prior_kitti": f"{PRIOR} (KITTI heights)"}


@dataclass
class Job:
    folder: Path
    overrides: dict[str, str]
    metrics: dict | None = None
    #: metrics.json's "run" (seed, balancing counts, timings)
    run: dict | None = None
    error: str | None = None
    #: its metrics.json says "trained": false (no training step): left out of the figures
    untrained: bool = False

    @property
    def status(self) -> str:
        if self.metrics:
            return "finished"
        return "untrained" if self.untrained else "failed" if self.error else "unfinished"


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


def read_jobs(sweep_dir: Path) -> list[Job]:
    jobs = []
    for folder in sorted((p for p in sweep_dir.iterdir() if (p / ".hydra").is_dir()),
                         key=lambda p: (len(p.name), p.name)):
        overrides = yaml.safe_load((folder / ".hydra" / "overrides.yaml").read_text()) or []
        job = Job(folder, dict(o.split("=", 1) for o in overrides if "=" in o))
        if (folder / "metrics.json").is_file():
            result = json.loads((folder / "metrics.json").read_text())
            job.run = result.get("run") or {}
            if job.run.get("trained", True):
                job.metrics = result["metrics"]
            else:
                job.untrained = True
                job.error = "the model took no training step (metrics.json: \"trained\": false)"
        elif (folder / "failed.json").is_file():
            job.error = json.loads((folder / "failed.json").read_text())["error"]
        jobs.append(job)
    return jobs


def swept_keys(jobs: list[Job]) -> list[str]:
    keys: list[str] = []
    for job in jobs:
        keys += [k for k in job.overrides if k not in keys]
    return [k for k in keys if k not in REPEAT_KEYS
            and len({job.overrides.get(k) for job in jobs}) > 1]


def _mean_spread(values: list[float]) -> tuple[float, float]:
    values = [v for v in values if v is not None and np.isfinite(v)]
    if not values:
        return float("nan"), float("nan")
    return float(np.mean(values)), float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def _series(name: str, runs: list[dict], kind: str) -> Series:
    """kind "class" or "bin": per-category mean/spread over the runs' metrics."""
    cats = CLASS_NAMES if kind == "class" else BIN_NAMES
    source = "per_class" if kind == "class" else "per_bin"
    mean, spread = {}, {}
    for cat in cats:
        values = [r[source][cat]["mae"] for r in runs if cat in r.get(source, {})
                  and r[source][cat]["mae"] is not None]
        if values:
            mean[cat], spread[cat] = _mean_spread(values)
    return Series(name, mean, spread, _mean_spread([r["mae_weighted"] for r in runs]),
                  _mean_spread([r["mae_unweighted"] for r in runs]), len(runs))


def collect(sweep_dir: str | Path) -> SweepSummary:
    """Figures, table and summary of a sweep folder from the jobs that finished."""
    sweep_dir = Path(sweep_dir)
    jobs = read_jobs(sweep_dir)
    keys = swept_keys(jobs)
    summary = SweepSummary(sweep_dir, jobs, keys)
    finished_jobs: dict[str, list[Job]] = {}
    for job in jobs:
        finished_jobs.setdefault(series_name(job, keys), [])
        if job.metrics:
            finished_jobs[series_name(job, keys)].append(job)
    groups = {name: [job.metrics for job in js] for name, js in finished_jobs.items()}
    finished = [job.metrics for job in jobs if job.metrics]
    if finished:
        first = finished[0]  # the test set and the baseline are the same for every job
        plotted = {}
        for kind, categories, title, xlabel, png in (
                ("class", CLASS_NAMES, "MAE per class", "class", "classwise.png"),
                ("bin", BIN_NAMES, "MAE per distance bin", "distance (m)", "distancewise.png")):
            series = [_series(name, runs, kind) for name, runs in groups.items() if runs]
            baseline = (_series(BASELINE, [first["baseline"]], kind)
                        if first["baseline"].get("n") else None)
            priors = {key: _series(name, runs, kind)
                      for key, name in PRIOR_ROWS.items()
                      if (runs := [m[key] for m in finished if m.get(key, {}).get("n")])}
            present = [c for c in categories if any(c in x.mean for x in series)]
            prior = priors.get("prior")
            if prior is not None:
                prior = Series(PRIOR, prior.mean, prior.spread, prior.weighted,
                               prior.unweighted, prior.n_runs)
            fig, drawn = bar_plot(series, present, title, xlabel, baseline, prior)
            with atomic_path(sweep_dir / png) as tmp:
                fig.savefig(tmp, format="png", dpi=120)
            _tensorboard_figure(sweep_dir, f"sweep/{png[:-4]}", fig)
            summary.figures.append(sweep_dir / png)
            plotted[kind] = (series, baseline, present, drawn, priors)
        summary.classwise, summary.distancewise = plotted["class"][3], plotted["bin"][3]
        summary.series, summary.baseline = plotted["class"][0], plotted["class"][1]
        summary.prior = plotted["class"][4].get("prior")
        summary.paired = paired_comparison(finished_jobs)
        if keys == [TRAIN_OBJECTS_KEY]:
            _learning_curve(summary, finished_jobs, summary.baseline)
        _write_table(summary, first, plotted)
    atomic_write_json(sweep_dir / "sweep_summary.json", {
        "swept": keys, "figures": [str(p) for p in summary.figures],
        "jobs": [{"folder": str(j.folder), "overrides": j.overrides, "status": j.status,
                  "error": j.error} for j in jobs]})
    return summary


def series_name(job: Job, keys: list[str]) -> str:
    return ", ".join(f"{k}={job.overrides.get(k, '-')}" for k in keys) or "runs"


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
            entry[kind] = _mean_spread(diffs)
            entry[f"{kind}_lower"] = int(sum(d < 0 for d in diffs))
        out[name] = entry
    return out


def _learning_curve(summary: SweepSummary, jobs_by_series: dict[str, list[Job]],
                    baseline: Series | None) -> None:
    """learning_curve.png and .md: one point per train_objects value, at the mean number of
    training objects its runs had (a value of null: all of the train split)."""
    sizes = {name: float(np.mean([j.run["balancing"]["train_objects"] for j in js]))
             for name, js in jobs_by_series.items() if js}
    points = [CurvePoint(sizes[name],
                         _mean_spread([j.metrics["mae_weighted"] for j in jobs_by_series[name]]),
                         _mean_spread([j.metrics["mae_unweighted"] for j in jobs_by_series[name]]),
                         len(jobs_by_series[name]), _size_label(name, sizes[name]))
              for name in sizes]
    # the prior's heights are fitted on each run's training objects: the flat line is the
    # prior of the largest training set
    largest = jobs_by_series[max(sizes, key=sizes.get)]
    prior_runs = [j.metrics["prior"] for j in largest if j.metrics.get("prior", {}).get("n")]
    prior = _series(f"{PRIOR} (training heights)", prior_runs, "class") if prior_runs else None
    fig, _ = curve_plot(points, "MAE against training objects", baseline, prior)
    with atomic_path(summary.folder / "learning_curve.png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    _tensorboard_figure(summary.folder, "sweep/learning_curve", fig)
    summary.figures.append(summary.folder / "learning_curve.png")
    summary.curve = sorted(points, key=lambda p: p.objects)
    md = ["MAE in metres against the training objects: mean ± sample std (ddof = 1) over the "
          "runs (seeds) of each size.", "",
          "| training objects | runs | mae_weighted | mae_unweighted |", "|---|---|---|---|"]
    md += [f"| {p.objects:.0f} | {p.n_runs} | {p.weighted[0]:.3f} ± {p.weighted[1]:.3f} | "
           f"{p.unweighted[0]:.3f} ± {p.unweighted[1]:.3f} |" for p in summary.curve]
    for ref in (baseline, prior):
        if ref is not None:
            md.append(f"| {ref.name} | | {ref.weighted[0]:.3f} | {ref.unweighted[0]:.3f} |")
    atomic_write_text(summary.folder / "learning_curve.md", "\n".join(md) + "\n")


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


def _tensorboard_figure(sweep_dir: Path, tag: str, fig) -> None:
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(sweep_dir / "tensorboard")) as writer:
        writer.add_figure(tag, fig, close=True)


def _fmt(series: Series, cat: str | None = None) -> str:
    mean, spread = (series.mean.get(cat, np.nan), series.spread.get(cat, np.nan)) \
        if cat else series.weighted
    if not np.isfinite(mean):
        return ""
    return f"{mean:.3f}" if series.name == BASELINE else f"{mean:.3f} ± {spread:.3f}"


def _write_table(summary: SweepSummary, first: dict, plotted: dict) -> None:
    """Rows: series (mean ± sample std over seeds), the baseline, the priors (mean ± std over
    every job) and the test-object counts; columns: weighted and unweighted MAE, per class,
    per bin."""
    class_series, class_base, classes, _, class_priors = plotted["class"]
    bin_series, bin_base, _, _, bin_priors = plotted["bin"]
    header = (["series", "runs", "mae_weighted", "mae_unweighted"]
              + [f"mae/{c}" for c in classes] + [f"mae_bin/{b}" for b in BIN_NAMES])
    rows = []
    pairs = list(zip(class_series, bin_series))
    if class_base is not None:
        pairs.append((class_base, bin_base))
    pairs += [(class_priors[key], bin_priors[key]) for key in PRIOR_ROWS if key in class_priors]
    for cs, bs in pairs:
        unweighted = Series(cs.name, {}, {}, cs.unweighted, cs.unweighted)
        name = (f"{BASELINE} (on its {first['baseline']['n']} objects)" if cs.name == BASELINE
                else cs.name)
        rows.append([name, cs.n_runs, _fmt(cs), _fmt(unweighted)]
                    + [_fmt(cs, c) for c in classes] + [_fmt(bs, b) for b in BIN_NAMES])
    rows.append(["count (test objects)", "", first["n"], ""]
                + [first["per_class"][c]["count"] for c in classes]
                + [first["per_bin"][b]["count"] for b in BIN_NAMES])
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows([header, *rows])
    atomic_write_text(summary.folder / "sweep_results.csv", buf.getvalue())
    md = ["MAE in metres: mean ± sample standard deviation (ddof = 1) over the runs of each "
          "series (seeds).", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
    if summary.paired:
        md += ["", "Paired across seeds: series − the first series, seed by seed (mean ± "
               "sample std of the differences; lower: seeds on which the series' MAE is "
               "lower).", "", "| series | against | seeds | Δ weighted | lower | Δ unweighted "
               "| lower |", "|---|---|---|---|---|---|---|"]
        md += [f"| {name} | {p['against']} | {p['seeds']} | {p['weighted'][0]:+.3f} ± "
               f"{p['weighted'][1]:.3f} | {p['weighted_lower']} | {p['unweighted'][0]:+.3f} ± "
               f"{p['unweighted'][1]:.3f} | {p['unweighted_lower']} |"
               for name, p in summary.paired.items()]
    if summary.failed:
        md += ["", f"{len(summary.failed)} job(s) did not finish:"]
        md += [f"- {j.folder.name} ({', '.join(f'{k}={v}' for k, v in j.overrides.items())}): "
               f"{j.status}{': ' + j.error if j.error else ''}" for j in summary.failed]
    atomic_write_text(summary.folder / "sweep_results.md", "\n".join(md) + "\n")


def write_thumbnails(root: Path, out: Path) -> int:
    """`sweep_thumbnail` of every sweep folder under `root` -> `out`/<folder>.png (what the
    docs show: docs/figures/, in docs/results.md)."""
    if not root.is_dir():
        print(f"{root}: no such folder of sweeps", file=sys.stderr)
        return 1
    written = 0
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        image = sweep_thumbnail(folder)
        if image is None:
            continue
        ok, png = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if not ok:
            raise RuntimeError(f"{folder}: could not encode its thumbnail as PNG")
        with atomic_path(out / f"{folder.name}.png") as tmp:
            tmp.write_bytes(png.tobytes())
        print(f"{out / folder.name}.png ({image.shape[1]}x{image.shape[0]}, {len(png)} bytes)")
        written += 1
    if not written:
        print(f"{root}: no sweep folder with figures", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cdr.experiment.sweep", description=__doc__.splitlines()[0])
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
