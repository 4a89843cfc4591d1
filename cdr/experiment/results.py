"""Result files of a test run: `metrics.json` and `predictions.csv`, written atomically.

metrics.json, schema version 1:
    schema_version  1
    metrics         the test metrics (cdr.method.metrics.DistanceMetrics.compute): n, mae_weighted,
                    mae_unweighted, abs_rel, rmse, per_class {name: {mae, count}}, per_bin
                    {"lo-hi": {mae, count}}, baseline {... on the objects that have one, with
                    cdr_on_same_objects}, sigma {mean_m, within_1sigma, within_2sigma, nll}
                    (WKLD only), prior and prior_kitti {... the pinhole priors on the same
                    objects: training-split and KITTI heights, cdr.method.prior}
    by_split        the same per test split list when the test set has several (e.g. the
                    Eigen test frames alone: "eigen/test_files.txt")
    run             seed, protocol, config overrides, git commit, package versions, and
                    whatever the caller adds (checkpoint, data set, timings)
predictions.csv: object_id, cls, class, distance, prediction, sigma, baseline, prior,
prior_kitti (metres; empty where not applicable).
comparison.md: the model beside both pinhole priors (and the baseline where the objects have
one), MAE per class and per distance bin with counts: how a result is read (a model that does
not beat the prior has learned nothing)."""

from __future__ import annotations

import csv
import io
import subprocess
from importlib import metadata
from pathlib import Path

import numpy as np
import torch

from cdr import PROJECT_ROOT
from cdr.classes import CLASS_NAMES
from cdr.io import atomic_write_json, atomic_write_text
from cdr.method.metrics import metrics_from_rows
from cdr.method.prior import PRIOR_NAMES

SCHEMA_VERSION = 1
PACKAGES = ("cdr", "torch", "lightning", "torchmetrics", "hydra-core", "omegaconf", "numpy",
            "opencv-python-headless")


def package_versions() -> dict[str, str]:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def git_commit(root: Path = PROJECT_ROOT) -> str:
    """The checkout's commit, with "+dirty" when it has uncommitted changes."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (commit or "unknown") + ("+dirty" if dirty.strip() else "")


def metrics_by_split(rows: dict[str, torch.Tensor], splits: np.ndarray, with_sigma: bool
                     ) -> dict[str, dict]:
    """Metrics per split list of the test objects (`splits[i]` of the row with object id i)."""
    names = splits[rows["object_id"].numpy()]
    if len(set(names)) < 2:
        return {}
    return {name: metrics_from_rows({k: v[torch.from_numpy(names == name)] for k, v in rows.items()},
                             with_sigma) for name in sorted(set(names))}


def write_results(out_dir: str | Path, metrics: dict, rows: dict[str, torch.Tensor],
                  run: dict, by_split: dict | None = None) -> Path:
    """Write metrics.json and predictions.csv into `out_dir`; returns the metrics path."""
    out_dir = Path(out_dir)
    payload = {"schema_version": SCHEMA_VERSION, "metrics": metrics, "by_split": by_split or {},
               "run": {"git_commit": git_commit(), "packages": package_versions(), **run}}
    atomic_write_json(out_dir / "metrics.json", payload)
    atomic_write_text(out_dir / "predictions.csv", format_predictions(rows))
    atomic_write_text(out_dir / "comparison.md", comparison_table(metrics))
    return out_dir / "metrics.json"


#: the reference columns of comparison.md: metrics key -> heading
REFERENCES = {"prior": "prior, training heights", "prior_kitti": "prior, KITTI heights",
              "baseline": "Monodepth2-like"}


def comparison_table(metrics: dict) -> str:
    """Markdown: weighted and unweighted MAE, then MAE per class and per distance bin, of the
    model and of each reference present (the baseline on its own objects, so its n differs)."""
    refs = [k for k in REFERENCES if metrics.get(k, {}).get("n")]
    head = ["", "n", "CDR", *(REFERENCES[k] for k in refs)]
    if "baseline" in refs:
        head.insert(head.index(REFERENCES["baseline"]), "n (baseline)")

    def row(label: str, n, values: list) -> str:
        cells = [label, str(n)]
        for key, value in zip(["cdr", *refs], values):
            if key == "baseline":
                cells.append(str(value[1]))
                value = value[0]
            cells.append("" if value is None else f"{value:.2f}")
        return "| " + " | ".join(cells) + " |"

    def entry(source: dict, group: str, name: str, key: str):
        part = source.get(group, {}).get(name, {})
        value = part.get("mae")
        return (value, part.get("count", 0)) if key == "baseline" else value

    lines = ["MAE in metres; weighted = over all objects, unweighted = mean of the classes' MAEs.",
             "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for avg in ("mae_weighted", "mae_unweighted"):
        values = [metrics[avg]] + [(metrics[k][avg], metrics[k]["n"]) if k == "baseline"
                                   else metrics[k][avg] for k in refs]
        lines.append(row(avg.removeprefix("mae_"), metrics["n"], values))
    for group in ("per_class", "per_bin"):
        for name, part in metrics[group].items():
            if not part.get("count"):
                continue
            values = [part["mae"]] + [entry(metrics[k], group, name, k) for k in refs]
            lines.append(row(name + (" m" if group == "per_bin" else ""), part["count"], values))
    return "\n".join(lines) + "\n"


def format_predictions(rows: dict[str, torch.Tensor]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    columns = [k for k in ("distance", "prediction", "sigma", "baseline", *PRIOR_NAMES)
               if k in rows]
    writer.writerow(["object_id", "cls", "class", *columns])
    for i in range(len(rows["object_id"])):
        c = int(rows["cls"][i])
        writer.writerow([int(rows["object_id"][i]), c, CLASS_NAMES[c],
                         *(_num(rows[k][i]) for k in columns)])
    return buf.getvalue()


def _num(value) -> str:
    value = float(value)
    return "" if not np.isfinite(value) else f"{value:.4f}"
