"""Geometry against appearance (`make geometry-appearance DATA=synthetic`): what the crop's
features add to a head that knows the box, and whether the Eq. (3) decoder still matters.

    python -m cdr.experiment.geometry_appearance summary FOLDER
    python -m cdr.experiment.geometry_appearance untested FOLDER

FOLDER holds the make target's three sweeps (conf/experiment/geometry_appearance.yaml), each
job a head (conf/head/: appearance, geometry, both) and a seed:
- `detections/`: the base decoder over the training-set sizes, detection boxes;
- `detections-dummy/`: the dummy decoder, all data, detection boxes;
- `labels/`: both decoders, all data, label boxes; each job's `real/` holds eval.py's results
  of that model on real frames with label boxes.
Any other sweep folder named `detections-*` or `labels-*` (`hydra.sweep.dir=`) is read with
them, and a setting such a sweep varies beside the head (`model.feature_dropout=0.5,0.8`) is
named with its head ("both, model.feature_dropout=0.5"), a series of its own.

`summary` writes `summary.md` (a table per box source, the paired comparisons across seeds
against the geometry head and of the decoders, the real-frame results beside both pinhole
priors per class and per distance bin with counts), `summary.json` (the same numbers) and
`geometry_appearance.png` (weighted MAE against training objects, one line per head, the
pinhole prior and the Monodepth2-like baseline flat). `untested` prints the `labels/` jobs
whose `real/metrics.json` is missing or was computed from another checkpoint: the ones the
make target tests on real frames."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from cdr.errors import ConfigError, DataError, one_line_errors
from cdr.experiment.plots import BASELINE, CurvePoint, Series, curve_plot
from cdr.experiment.sweep.aggregate import CATEGORIES, PRIOR_ROWS, mean_spread, runs_series
from cdr.experiment.sweep.curve import TRAIN_OBJECTS_KEY, learning_curve
from cdr.experiment.sweep.figures import save_figure
from cdr.experiment.sweep.jobs import Job, read_jobs, swept_keys
from cdr.experiment.sweep.paired import paired_comparison
from cdr.io import atomic_write_json, atomic_write_text

HEADS = ("appearance", "geometry", "both")
#: the head every other is compared with, seed by seed
REFERENCE = "geometry"
DECODERS = ("base", "dummy")
#: the sweeps of the make target: sub-folder -> what its jobs vary beside head and seed
SWEEPS = {"detections": "detection boxes, base decoder, by training-set size",
          "detections-dummy": "detection boxes, dummy decoder, all data",
          "labels": "label boxes, both decoders, all data"}
#: the box source of a sweep folder: its name up to the first "-"
BOX_SOURCES = ("detections", "labels")
#: what tells a job's setting apart, beside any other swept key
SETTING_KEYS = ("head", "decoder", TRAIN_OBJECTS_KEY)
ALL = "null"
REAL = "real"
KINDS = ("weighted", "unweighted")


def setting(job: Job, other_keys: Sequence[str] = ()) -> tuple[str, str, str]:
    """(head, decoder, training-set size as asked for) of a job, the defaults filled in; the
    head names the job's values of `other_keys` (settings swept beside it)."""
    head = job.overrides.get("head", "appearance") + "".join(
        f", {k}={job.overrides[k]}" for k in other_keys if k in job.overrides)
    return (head, job.overrides.get("decoder", "base"),
            job.overrides.get(TRAIN_OBJECTS_KEY, ALL).replace("None", ALL))


def grouped(jobs: list[Job]) -> dict[tuple[str, str, str], list[Job]]:
    """The finished jobs by setting, in head order, then decoder, then size as they came."""
    other = [k for k in swept_keys(jobs) if k not in SETTING_KEYS]
    groups: dict[tuple[str, str, str], list[Job]] = {}
    for job in jobs:
        if job.metrics:
            groups.setdefault(setting(job, other), []).append(job)
    order = {h: i for i, h in enumerate(HEADS)}
    return dict(sorted(groups.items(), key=lambda kv: (
        order.get(kv[0][0].split(",")[0], len(HEADS)), kv[0][0] not in order, kv[0][0],
        kv[0][1])))


def real_metrics(job: Job) -> dict | None:
    """eval.py's results on real frames of a label-box job, if computed from the checkpoint
    its own metrics.json was; None otherwise."""
    path = job.folder / REAL / "metrics.json"
    if not job.metrics or not path.is_file():
        return None
    try:
        result = json.loads(path.read_text())
        tested = result["run"].get("checkpoint_sha256")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return result["metrics"] if tested and tested == job.run.get("checkpoint_sha256") else None


def sweeps(folder: Path) -> dict[str, list[Job]]:
    """The jobs of each box source's sweep folders (`detections`, `detections-*`, `labels`,
    `labels-*`)."""
    found: dict[str, list[Job]] = {}
    for sweep in sorted(p for p in Path(folder).iterdir() if p.is_dir()):
        source = sweep.name.split("-", 1)[0]
        if source in BOX_SOURCES:
            found.setdefault(source, []).extend(read_jobs(sweep))
    return found


def untested(folder: Path) -> list[Path]:
    """The finished label-box jobs without real-frame results of their checkpoint."""
    labels = sweeps(Path(folder)).get("labels")
    if labels is None:
        raise DataError(Path(folder) / "labels", "no such sweep folder (run the label-box "
                        "sweep first)")
    return [job.folder for job in labels if job.metrics and real_metrics(job) is None]


def _cell(value: list[float], n: int) -> str:
    """mean ± sd over n runs, the mean alone for one; empty for none."""
    mean, sd = value
    if not np.isfinite(mean):
        return ""
    return f"{mean:.3f}" if n == 1 else f"{mean:.3f} ± {sd:.3f}"


def _counted(value: list[float], n: int) -> str:
    """_cell with the number of runs."""
    text = _cell(value, n)
    return f"{text} (n={n})" if text else ""


def _references(groups: dict[tuple[str, str, str], list[Job]]) -> dict[str, Series]:
    """The Monodepth2-like baseline (the same for every job: the first's) and both pinhole
    priors, whose heights are fitted on each run's training objects: over the jobs that
    trained on all data (on every job where none did)."""
    jobs = ([j for key, js in groups.items() if key[2] == ALL for j in js]
            or [j for js in groups.values() for j in js])
    refs = {}
    first = jobs[0].metrics
    if first.get("baseline", {}).get("n"):
        refs[BASELINE] = runs_series(f"{BASELINE}-like (on its {first['baseline']['n']} "
                                     "objects)", [first["baseline"]], "class")
    for key, name in PRIOR_ROWS.items():
        if runs := [j.metrics[key] for j in jobs if j.metrics.get(key, {}).get("n")]:
            refs[key] = runs_series(name, runs, "class")
    return refs


def _numbers(groups: dict[tuple[str, str, str], list[Job]]) -> dict:
    """{"head/decoder/size": {"weighted": [mean, sd], "unweighted": ..., "runs", "objects"}}."""
    return {"/".join(key): {**{kind: list(mean_spread([j.metrics[f"mae_{kind}"] for j in js]))
                               for kind in KINDS},
                            "runs": len(js),
                            "objects": float(np.mean([j.run["balancing"]["train_objects"]
                                                      for j in js]))}
            for key, js in groups.items()}


def _paired(groups: dict[tuple[str, str, str], list[Job]], against: str, vary: int
            ) -> list[dict]:
    """Seed by seed, each setting against the one that differs from it only in position
    `vary` of (head, decoder, size), which is `against` there: series − reference."""
    rows = []
    for key, jobs in groups.items():
        if key[vary] == against:
            continue
        ref = groups.get(key[:vary] + (against,) + key[vary + 1:])
        if not ref:
            continue
        pair = paired_comparison({against: ref, key[vary]: jobs}).get(key[vary])
        if pair is None:  # no seed in common
            continue
        rows.append({"setting": "/".join(key), "against": against, "seeds": pair["seeds"],
                     **{kind: list(pair[kind]) for kind in KINDS},
                     **{f"{kind}_lower": pair[f"{kind}_lower"] for kind in KINDS}})
    return rows


def _paired_table(title: str, rows: list[dict]) -> list[str]:
    if not rows:
        return []
    lines = ["", title, "", "| head / decoder / size | against | seeds | Δ weighted | lower "
             "| Δ unweighted | lower |", "|---|---|---|---|---|---|---|"]
    return lines + [f"| {r['setting']} | {r['against']} | {r['seeds']} | "
                    f"{r['weighted'][0]:+.3f} ± {r['weighted'][1]:.3f} | {r['weighted_lower']} "
                    f"| {r['unweighted'][0]:+.3f} ± {r['unweighted'][1]:.3f} | "
                    f"{r['unweighted_lower']} |" for r in rows]


def _size_name(size: str, objects: float) -> str:
    return f"all ({objects:.0f})" if size == ALL else size


def _results_table(numbers: dict, refs: dict[str, Series]) -> list[str]:
    """A row per setting of `numbers` (_numbers: mean ± sd over seeds, n), then the
    references."""
    lines = ["| head | decoder | training objects | weighted | unweighted |",
             "|---|---|---|---|---|"]
    for key, value in numbers.items():
        head, decoder, size = key.split("/")
        lines.append(f"| {head} | {decoder} | {_size_name(size, value['objects'])} | "
                     f"{_counted(value['weighted'], value['runs'])} | "
                     f"{_counted(value['unweighted'], value['runs'])} |")
    for ref in refs.values():
        lines.append(f"| {ref.name} | | | {_counted(list(ref.weighted), ref.n_runs)} | "
                     f"{_counted(list(ref.unweighted), ref.n_runs)} |")
    return lines


def _breakdown_tables(groups: dict, refs: dict[str, Series]) -> list[str]:
    """Per class and per distance bin: a column per setting and per prior, counts given."""
    first = next(iter(groups.values()))[0].metrics
    lines = []
    for kind, (categories, source) in CATEGORIES.items():
        series = [runs_series("/".join(key[:2]), [j.metrics for j in js], kind)
                  for key, js in groups.items()]
        series += [runs_series(ref.name, [j.metrics[key] for js in groups.values()
                                          for j in js], kind)
                   for key, ref in refs.items() if key in PRIOR_ROWS]
        lines += ["", f"| {source.replace('_', ' ')} | n | " + " | ".join(s.name for s in series)
                  + " |", "|" + "---|" * (len(series) + 2)]
        for cat in categories:
            count = first[source].get(cat, {}).get("count")
            if count:
                lines.append(f"| {cat} | {count} | " + " | ".join(
                    _cell([s.mean.get(cat, np.nan), s.spread.get(cat, np.nan)], s.n_runs)
                    for s in series) + " |")
    return lines


def _curve(groups: dict) -> tuple[dict[str, list[CurvePoint]], Series | None]:
    """The detection sweep's points per head (base decoder), and the prior of its largest
    training set."""
    lines, prior = {}, None
    for head in dict.fromkeys(h for h, _, _ in groups):
        by_size = {f"{TRAIN_OBJECTS_KEY}={size}": js for (h, d, size), js in groups.items()
                   if h == head and d == "base"}
        if by_size:
            lines[head], prior = learning_curve(by_size)
    return lines, prior


def _section(title: str, jobs: list[Job], text: list[str], out: dict, name: str,
             breakdown: bool = False) -> tuple[dict, dict[str, Series]]:
    """One box source's table and paired comparisons, added to `text` and `out[name]`;
    returns its jobs by setting and its references."""
    groups = grouped(jobs)
    if not groups:
        text += ["", f"## {title}", "", "No finished jobs."]
        return groups, {}
    refs = _references(groups)
    numbers = _numbers(groups)
    first = next(iter(groups.values()))[0].metrics
    text += ["", f"## {title}", "", f"{first['n']} test objects; MAE in metres, mean ± "
             "sample sd over seeds (n runs).", "", *_results_table(numbers, refs)]
    heads = _paired(groups, REFERENCE, 0)
    decoders = _paired(groups, "base", 1)
    text += _paired_table("Paired across seeds, each head against the geometry head (Δ = "
                          "head − geometry; lower: seeds on which the head is lower):", heads)
    text += _paired_table("Paired across seeds, the dummy decoder against the base (Δ = "
                          "dummy − base):", decoders)
    if breakdown:
        text += _breakdown_tables(groups, refs)
    out[name] = {"results": numbers, "paired_heads": heads,
                 "paired_decoders": decoders,
                 "references": {r.name: {"weighted": list(r.weighted),
                                         "unweighted": list(r.unweighted)}
                                for r in refs.values()}}
    return groups, refs


def summarise(folder: str | Path) -> dict:
    """summary.md, summary.json and geometry_appearance.png of the make target's folder;
    returns summary.json's content."""
    folder = Path(folder)
    found = sweeps(folder) if folder.is_dir() else {}
    if not found:
        raise DataError(folder, "holds none of " + ", ".join(f"{s}/" for s in SWEEPS)
                        + " (run `make geometry-appearance DATA=synthetic` first)")
    text = ["# Geometry against appearance", "",
            "Heads: appearance (the paper's CDR head on the frozen features), geometry (the "
            "box inputs alone), both (features and box inputs)."]
    out: dict = {"folder": str(folder)}
    groups, refs = _section("Detection boxes, synthetic test split",
                            found.get("detections", []), text, out, "detections")
    labels = found.get("labels", [])
    _section("Label boxes, synthetic test split", labels, text, out, "labels")
    real = [replace(j, metrics=m) for j in labels if (m := real_metrics(j)) is not None]
    if real:
        _section(f"Label boxes, real frames ({real[0].metrics['n']} objects)", real, text,
                 out, "real", breakdown=True)
    else:
        text += ["", "## Real frames", "", "Not tested (no labels/*/real/metrics.json of the "
                 "jobs' checkpoints: give REAL=<kitti object root>)."]
    failed = [j for js in found.values() for j in js if j.status != "finished"]
    if failed:
        text += ["", f"{len(failed)} job(s) did not finish:"] + [
            f"- {j.folder}: {j.status}{': ' + j.error if j.error else ''}" for j in failed]
    out["failed"] = [str(j.folder) for j in failed]
    lines, prior = _curve(groups)
    if lines:
        # room for every point within twice the prior's MAE; a point beyond is named
        top = 2 * prior.weighted[0] if prior is not None else None
        fig, _ = curve_plot(lines, "Weighted MAE against training objects (detection boxes)",
                            refs.get(BASELINE), prior, kinds=("weighted",), top=top)
        out["figure"] = str(save_figure(folder, "geometry_appearance.png", fig))
        text += ["", f"Figure: {Path(out['figure']).name}."]
    atomic_write_text(folder / "summary.md", "\n".join(text) + "\n")
    atomic_write_json(folder / "summary.json", out)
    return out


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args in (["-h"], ["--help"]):
        print(__doc__)
        return 0
    with one_line_errors():
        if len(args) != 2 or args[0] not in ("summary", "untested"):
            raise ConfigError("usage: python -m cdr.experiment.geometry_appearance "
                              "summary|untested <folder of make geometry-appearance>")
        if args[0] == "untested":
            print("\n".join(str(p) for p in untested(Path(args[1]))))
            return 0
        summarise(args[1])
        print((Path(args[1]) / "summary.md").read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
