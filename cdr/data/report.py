"""Reporting: the problems of each frame, the summary of a prepared data set (summary.json,
summary.txt) and what a reused table's recorded problems get."""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import numpy as np

from cdr.classes import CLASS_NAMES
from cdr.data.crops import CropSpec
from cdr.data.process import FrameResult
from cdr.data.spec import DataSpec
from cdr.errors import DataError

log = logging.getLogger(__name__)

#: drops that are selection, not problems: counted silently
SILENT_REASONS = frozenset({"type_not_used", "class_not_used", "below_threshold",
                            "no_depth_in_box", "no_depth_in_band"})


def frame_problems(res: FrameResult) -> list[tuple[str, str]]:
    """(reason, message) of every problem of a frame, in the order they are listed."""
    problems = ([res.error] if res.error else []) + res.warnings
    return problems + [d for d in res.drops if d[0] not in SILENT_REASONS]


def report_reused(table_dir: Path, summary: dict, strict: bool) -> None:
    """A table built before: its recorded problems stop a strict run, or get one line."""
    problems = summary["problems"]
    log.info("reusing object table %s", table_dir / "objects.csv")
    if not problems:
        return
    where = (f"{len(problems)} problem{'s' if len(problems) > 1 else ''} recorded in "
             f"{table_dir / 'summary.txt'}")
    if strict:
        path, problem = problems[0].split(": ", 1) if ": " in problems[0] else ("", problems[0])
        raise DataError(path, f"{problem} (data.strict=true; {where})", "recorded_problem")
    log.warning("reused object table has %s", where)


def summary(spec: DataSpec, crop: CropSpec, refs, list_report: dict, results, rows) -> dict:
    """summary.json: frames and objects counted per split, class and reason, the problems."""
    per_class = {split: Counter() for split in ("pool", "test")}
    for row in rows:
        per_class[row["source_split"]][CLASS_NAMES[row["cls"]]] += 1
    dropped = Counter(reason for r in results for reason, _ in r.drops)
    frames_left_out = Counter(r.error[0] for r in results if r.error)
    problems = [message for r in results for _, message in frame_problems(r)]
    lidar_dropped = sum(r.lidar_not_finite for r in results)
    lidar = [r.n_lidar_in_image for r in results if not r.error]
    return {
        "data": asdict(spec), "crop": crop.as_dict(),
        "frames": {"listed": len(refs), "prepared": len(refs) - sum(frames_left_out.values()),
                   "left_out": dict(frames_left_out), **list_report},
        "objects": {"total": len(rows),
                    "per_class": {s: {n: per_class[s][n] for n in CLASS_NAMES if per_class[s][n]}
                                  for s in per_class},
                    "with_baseline": int(sum(np.isfinite(r["baseline"]) for r in rows))},
        "dropped_objects": dict(sorted(dropped.items())),
        "dropped_lidar_points": {"not_finite": lidar_dropped} if lidar_dropped else {},
        "lidar_values_in_image": {"mean": float(np.mean(lidar)) if lidar else 0.0,
                                  "min": int(min(lidar, default=0)),
                                  "max": int(max(lidar, default=0))},
        "baseline_invalid_values": int(sum(r.baseline_invalid for r in results)),
        "problems": problems,
    }


def format_summary(summary: dict) -> str:
    """The summary as a short human-readable text."""
    f, o = summary["frames"], summary["objects"]
    lines = [f"data set {summary['data']['name']}: {f['prepared']} of {f['listed']} frames "
             f"prepared, {o['total']} objects ({o['with_baseline']} with a baseline)"]
    for split, counts in o["per_class"].items():
        if counts:
            lines.append(f"  {split:5s} " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    if f["left_out"]:
        lines.append("  frames left out: " + ", ".join(f"{k} {v}" for k, v in f["left_out"].items()))
    for key in ("skipped_right_camera", "missing_frames"):
        if f.get(key):
            lines.append(f"  {key.replace('_', ' ')}: {f[key]}")
    if summary["dropped_objects"]:
        lines.append("  objects dropped: " + ", ".join(
            f"{k} {v}" for k, v in summary["dropped_objects"].items()))
    if summary["dropped_lidar_points"]:
        lines.append("  LIDAR points dropped: " + ", ".join(
            f"{k} {v}" for k, v in summary["dropped_lidar_points"].items()))
    if summary["baseline_invalid_values"]:
        lines.append(f"  invalid Monodepth2 values (not averaged): "
                     f"{summary['baseline_invalid_values']}")
    if summary["problems"]:
        lines.append(f"  {len(summary['problems'])} problems (see summary.json):")
        lines += [f"    {p}" for p in summary["problems"][:20]]
    return "\n".join(lines) + "\n"
