"""The realism report: the synthetic world beside real KITTI frames, statistic by statistic.

    python -m cdr.synthetic.realism --real KITTI_OBJECT_ROOT [--synthetic ROOT|PRESET]
        --out FOLDER [--cache DIR] [--workers N]

Both sides go through the project's own preparation (`cdr.data.prepare`): the same integer
boxes, the same LIDAR ground truth (PAPER.md's band mean of velodyne x, "distance" below; not
the label's z), so a difference in the report is a difference of the worlds, not of the
measurement. Per class (and over all objects): the label's 3D dimensions, the implied height
d · h_box / f_y from label boxes and (where the root has them) detection boxes, box width,
height, aspect ratio and distance (quantiles and the two-sample Kolmogorov-Smirnov statistic
with its critical value at α = 0.01), truncation and occlusion shares, histograms of the
viewing angle alpha and of rotation_y, and colour and contrast statistics of the box crops.
Writes realism.json, realism.md and crops.png into FOLDER (each atomically)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from cdr import PROJECT_ROOT
from cdr.classes import CLASS_NAMES
from cdr.data.boxes import BoxDropped, integer_box, read_labels
from cdr.data.crops import CropSpec
from cdr.data.kitti_object import image_path_for, split_root
from cdr.data.prepare import DataSpec, prepare
from cdr.data.readers import read_image_rgb
from cdr.errors import DataError, one_line_errors
from cdr.io import atomic_path, atomic_write_json, atomic_write_text
from cdr.synthetic.dataset import ensure_dataset

#: the KS test's level: D above critical_value(n, m) rejects "same distribution" at 1 %
KS_ALPHA = 0.01
QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)
#: alpha / rotation_y histogram: 8 bins of 45 degrees over [-pi, pi)
ANGLE_BINS = np.linspace(-math.pi, math.pi, 9)
#: box crops are resized to this square before colour and edge statistics (scale-free)
STAT_SIDE = 48
#: Canny thresholds of the edge density (8-bit grey levels)
CANNY = (60, 150)
ALL = "all"


# ---------------------------------------------------------------------------------------------
# Statistics


def ks_statistic(a, b) -> float:
    """Two-sample Kolmogorov-Smirnov statistic: sup |F_a - F_b| over the pooled sample."""
    a, b = np.sort(np.asarray(a, dtype=np.float64)), np.sort(np.asarray(b, dtype=np.float64))
    if not len(a) or not len(b):
        return float("nan")
    pooled = np.concatenate([a, b])
    fa = np.searchsorted(a, pooled, side="right") / len(a)
    fb = np.searchsorted(b, pooled, side="right") / len(b)
    return float(np.abs(fa - fb).max())


def ks_critical(n: int, m: int, alpha: float = KS_ALPHA) -> float:
    """The asymptotic critical value c(α) · sqrt((n + m) / (n m)), c(α) = sqrt(-ln(α/2) / 2)
    (1.628 at α = 0.01): a KS statistic above it rejects equal distributions at level α."""
    if not n or not m:
        return float("nan")
    return math.sqrt(-math.log(alpha / 2) / 2) * math.sqrt((n + m) / (n * m))


def _quantiles(x) -> list[float]:
    x = np.asarray(x, dtype=np.float64)
    return [float(q) for q in np.quantile(x, QUANTILES)] if len(x) else []


def _moments(x) -> dict:
    x = np.asarray(x, dtype=np.float64)
    if not len(x):
        return {"n": 0}
    return {"n": int(len(x)), "mean": float(x.mean()), "sd": float(x.std()),
            "median": float(np.median(x))}


def crop_statistics(image: np.ndarray, box) -> dict:
    """Colour and contrast of one box's pixels: mean RGB (0..255), the per-channel sd, RMS
    contrast (sd of the luminance over 0..1) and edge density (share of Canny edge pixels
    once the crop is resized to STAT_SIDE², so near and far boxes are measured alike)."""
    x1, y1, x2, y2 = box
    crop = image[y1:y2, x1:x2]
    small = cv2.resize(crop, (STAT_SIDE, STAT_SIDE), interpolation=cv2.INTER_AREA)
    pixels = small.reshape(-1, 3).astype(np.float64)
    grey = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
    return {"mean_rgb": pixels.mean(axis=0), "sd_rgb": pixels.std(axis=0),
            "rms_contrast": float(grey.astype(np.float64).std() / 255.0),
            "edge_density": float((cv2.Canny(grey, *CANNY) > 0).mean())}


# ---------------------------------------------------------------------------------------------
# Objects of one root


def prepare_root(root: Path, boxes: str, cache_dir: Path, num_workers: int):
    """The object table `prepare` builds from a KITTI-layout root (a synthetic root brings its
    detections and disparities)."""
    training = split_root(root)
    detections = training / "yolo"
    disparities = training / "monodepth2"
    spec = DataSpec(name=f"realism_{Path(root).name}_{boxes}", root=str(root), boxes=boxes,
                    detections=str(detections) if detections.is_dir() else None,
                    disparities=str(disparities) if disparities.is_dir() else None,
                    cache_dir=str(cache_dir), num_workers=num_workers)
    return prepare(spec, CropSpec()).load_table()


def label_objects(root: Path, table) -> dict[str, np.ndarray]:
    """Per prepared label-box object: its class, KITTI type, box, LIDAR distance and f_y (the
    table's), its label line's dimensions, alpha, rotation_y, truncation and occlusion, and
    the colour statistics of its pixels."""
    base = split_root(root)
    cols = {k: [] for k in ("cls", "type", "w_box", "h_box", "distance", "fy", "h", "w", "l",
                            "alpha", "rotation_y", "truncated", "occluded", "mean_rgb",
                            "sd_rgb", "rms_contrast", "edge_density", "frame", "box")}
    rows_by_frame: dict[str, list[int]] = {}
    for i, frame in enumerate(table["frame"]):
        rows_by_frame.setdefault(str(frame), []).append(i)
    for frame, rows in rows_by_frame.items():
        image = read_image_rgb(Path(root) / table["image"][rows[0]])
        height, width = image.shape[:2]
        by_box = {}
        for obj in read_labels(base / "label_2" / f"{frame}.txt"):
            try:
                key = (obj.type, *integer_box(*obj.box, width, height))
            except BoxDropped:  # prepare dropped it too: not in the table
                continue
            by_box.setdefault(key, obj)
        for i in rows:
            box = tuple(int(table[c][i]) for c in ("x1", "y1", "x2", "y2"))
            obj = by_box.get((str(table["label_type"][i]), *box))
            if obj is None:
                raise DataError(base / "label_2" / f"{frame}.txt", f"no label line for the "
                                f"prepared box {box}", "realism_label_missing")
            stats = crop_statistics(image, box)
            for k, v in (("cls", int(table["cls"][i])), ("type", obj.type),
                         ("w_box", box[2] - box[0]), ("h_box", box[3] - box[1]),
                         ("distance", float(table["distance"][i])),
                         ("fy", float(table["fy"][i])), ("h", obj.dimensions[0]),
                         ("w", obj.dimensions[1]), ("l", obj.dimensions[2]),
                         ("alpha", obj.alpha), ("rotation_y", obj.rotation_y),
                         ("truncated", obj.truncated), ("occluded", obj.occluded),
                         ("frame", frame), ("box", box), *stats.items()):
                cols[k].append(v)
    return {k: np.array(v) if k not in ("type", "frame", "box") else v
            for k, v in cols.items()}


def detection_objects(table) -> dict[str, np.ndarray]:
    """Per prepared detection (confidence > the threshold, with ground truth): class, box
    height, LIDAR distance and f_y."""
    return {"cls": np.asarray(table["cls"], dtype=np.int64),
            "h_box": np.asarray(table["y2"] - table["y1"], dtype=np.float64),
            "distance": np.asarray(table["distance"], dtype=np.float64),
            "fy": np.asarray(table["fy"], dtype=np.float64)}


def implied_height(objs) -> np.ndarray:
    """d · h_box / f_y: the height the pinhole model gives an object of this box and distance
    (PAPER.md's prior inverted)."""
    return objs["distance"] * objs["h_box"] / objs["fy"]


# ---------------------------------------------------------------------------------------------
# One side's summary and the comparison


def _select(objs, cls: int | None):
    mask = np.ones(len(objs["cls"]), dtype=bool) if cls is None else objs["cls"] == cls
    return {k: (v[mask] if isinstance(v, np.ndarray) else [x for x, m in zip(v, mask) if m])
            for k, v in objs.items()}


def side_summary(labels, detections=None) -> dict:
    """The statistics of one side's objects of one class."""
    n = len(labels["cls"])
    out = {"n": n}
    if not n:
        return out
    aspect = labels["w_box"] / labels["h_box"]
    occluded = np.asarray(labels["occluded"])
    out.update({
        "types": {t: labels["type"].count(t) for t in sorted(set(labels["type"]))},
        "dimensions": {k: _moments(labels[k]) for k in ("h", "w", "l")},
        "implied_height_labels": _moments(implied_height(labels)),
        "box_width_px": _quantiles(labels["w_box"]), "box_height_px": _quantiles(labels["h_box"]),
        "aspect_ratio": _quantiles(aspect), "distance_m": _quantiles(labels["distance"]),
        "truncated_share": float(np.mean(labels["truncated"] > 0)),
        "occlusion_shares": [float(np.mean(occluded == k)) for k in range(4)],
        "alpha_histogram": np.histogram(labels["alpha"], ANGLE_BINS)[0].tolist(),
        "rotation_y_histogram": np.histogram(labels["rotation_y"], ANGLE_BINS)[0].tolist(),
        "mean_rgb": labels["mean_rgb"].mean(axis=0).tolist(),
        "sd_rgb": labels["sd_rgb"].mean(axis=0).tolist(),
        "rms_contrast": _moments(labels["rms_contrast"]),
        "edge_density": _moments(labels["edge_density"]),
    })
    if detections is not None and len(detections["cls"]):
        out["implied_height_detections"] = _moments(implied_height(detections))
    return out


KS_KEYS = {"aspect_ratio": lambda o: o["w_box"] / o["h_box"], "distance_m": lambda o: o["distance"],
           "box_height_px": lambda o: o["h_box"], "box_width_px": lambda o: o["w_box"],
           "implied_height_labels": implied_height, "rms_contrast": lambda o: o["rms_contrast"],
           "edge_density": lambda o: o["edge_density"]}


def compare(synthetic_labels, real_labels, synthetic_detections=None) -> dict:
    """Per class present on either side, and over all objects: both sides' summaries and the
    KS statistics (with the critical value at KS_ALPHA for the two sample sizes)."""
    classes = sorted(set(synthetic_labels["cls"].tolist()) | set(real_labels["cls"].tolist()))
    report = {}
    for cls in [None, *classes]:
        name = ALL if cls is None else CLASS_NAMES[cls]
        syn, real = _select(synthetic_labels, cls), _select(real_labels, cls)
        det = None if synthetic_detections is None else _select(synthetic_detections, cls)
        n, m = len(syn["cls"]), len(real["cls"])
        report[name] = {
            "synthetic": side_summary(syn, det), "real": side_summary(real),
            "ks": {k: ks_statistic(f(syn), f(real)) if n and m else float("nan")
                   for k, f in KS_KEYS.items()},
            "ks_critical": ks_critical(n, m)}
    return report


# ---------------------------------------------------------------------------------------------
# Writing


def _fmt(x, digits=2) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else \
        f"{x:.{digits}f}"


def format_markdown(report: dict, meta: dict) -> str:
    lines = [f"# Realism report: synthetic `{meta['synthetic']}` vs real `{meta['real']}`", "",
             "Distances are the project's LIDAR ground truth (prepare's band mean of velodyne "
             "x), boxes the label boxes as prepare rounds them; implied height = d · h_box / "
             f"f_y. KS: two-sample Kolmogorov-Smirnov statistic; crit: its critical value at "
             f"α = {KS_ALPHA} for the two sample sizes.", ""]
    for name, entry in report.items():
        syn, real = entry["synthetic"], entry["real"]
        lines += [f"## {name}: {syn['n']} synthetic, {real['n']} real objects", ""]
        if not syn["n"] or not real["n"]:
            lines += ["(one side has no objects)", ""]
            continue
        lines += ["| statistic | synthetic | real | KS | crit |", "|---|---|---|---|---|"]
        for k in ("h", "w", "l"):
            s, r = syn["dimensions"][k], real["dimensions"][k]
            lines.append(f"| 3D {k} (m), mean ± sd | {_fmt(s['mean'])} ± {_fmt(s['sd'])} | "
                         f"{_fmt(r['mean'])} ± {_fmt(r['sd'])} | | |")
        s, r = syn["implied_height_labels"], real["implied_height_labels"]
        lines.append(f"| implied height, label boxes (m), mean / median | {_fmt(s['mean'])} / "
                     f"{_fmt(s['median'])} | {_fmt(r['mean'])} / {_fmt(r['median'])} | "
                     f"{_fmt(entry['ks']['implied_height_labels'])} | "
                     f"{_fmt(entry['ks_critical'])} |")
        if "implied_height_detections" in syn:
            s = syn["implied_height_detections"]
            lines.append(f"| implied height, detection boxes (m), mean / median (n={s['n']}) | "
                         f"{_fmt(s['mean'])} / {_fmt(s['median'])} | | | |")
        for k, unit in (("box_width_px", "px"), ("box_height_px", "px"),
                        ("aspect_ratio", "w/h"), ("distance_m", "m")):
            q = " / ".join(_fmt(x, 1 if unit != "w/h" else 2) for x in syn[k][1:4])
            qr = " / ".join(_fmt(x, 1 if unit != "w/h" else 2) for x in real[k][1:4])
            lines.append(f"| {k} ({unit}), quartiles | {q} | {qr} | {_fmt(entry['ks'][k])} | "
                         f"{_fmt(entry['ks_critical'])} |")
        lines.append(f"| truncated share | {_fmt(syn['truncated_share'])} | "
                     f"{_fmt(real['truncated_share'])} | | |")
        lines.append("| occlusion 0/1/2/3 shares | " + " / ".join(
            _fmt(x) for x in syn["occlusion_shares"]) + " | " + " / ".join(
            _fmt(x) for x in real["occlusion_shares"]) + " | | |")
        for k in ("alpha_histogram", "rotation_y_histogram"):
            lines.append(f"| {k.replace('_', ' ')} (8 × 45° from -180°) | "
                         f"{' '.join(map(str, syn[k]))} | {' '.join(map(str, real[k]))} | | |")
        lines.append("| crop mean RGB | " + ", ".join(f"{x:.0f}" for x in syn["mean_rgb"]) +
                     " | " + ", ".join(f"{x:.0f}" for x in real["mean_rgb"]) + " | | |")
        lines.append("| crop sd RGB | " + ", ".join(f"{x:.0f}" for x in syn["sd_rgb"]) +
                     " | " + ", ".join(f"{x:.0f}" for x in real["sd_rgb"]) + " | | |")
        for k in ("rms_contrast", "edge_density"):
            lines.append(f"| crop {k.replace('_', ' ')}, mean | {_fmt(syn[k]['mean'], 3)} | "
                         f"{_fmt(real[k]['mean'], 3)} | {_fmt(entry['ks'][k])} | "
                         f"{_fmt(entry['ks_critical'])} |")
        lines.append("")
    return "\n".join(lines)


def _tile(image: np.ndarray, box, side: int) -> np.ndarray:
    """A box with a quarter of its size as context, letterboxed into a side² tile."""
    x1, y1, x2, y2 = box
    mx, my = (x2 - x1) // 4, (y2 - y1) // 4
    H, W = image.shape[:2]
    crop = image[max(y1 - my, 0):min(y2 + my, H), max(x1 - mx, 0):min(x2 + mx, W)]
    scale = side / max(crop.shape[:2])
    crop = cv2.resize(crop, (max(1, round(crop.shape[1] * scale)),
                             max(1, round(crop.shape[0] * scale))), interpolation=cv2.INTER_AREA)
    tile = np.full((side, side, 3), 40, np.uint8)
    oy, ox = (side - crop.shape[0]) // 2, (side - crop.shape[1]) // 2
    tile[oy:oy + crop.shape[0], ox:ox + crop.shape[1]] = crop
    return tile


def crops_picture(sides: list[tuple[str, Path, dict]], per_row: int = 8, side: int = 96
                  ) -> np.ndarray:
    """One row per class and side: up to per_row crops spread evenly over the class's
    distances (nearest first), synthetic rows above real rows of the same class."""
    rows = []
    classes = sorted({c for _, _, objs in sides for c in objs["cls"].tolist()})
    for cls in classes:
        for title, root, objs in sides:
            idx = np.nonzero(objs["cls"] == cls)[0]
            if not len(idx):
                continue
            # spread over the distance range: evenly spaced ranks
            order = idx[np.argsort(objs["distance"][idx])]
            pick = order[np.linspace(0, len(order) - 1, min(per_row, len(order))).round()
                         .astype(int)]
            tiles = []
            images: dict[str, np.ndarray] = {}
            base = split_root(root)
            for i in pick:
                frame = objs["frame"][i]
                if frame not in images:
                    images[frame] = read_image_rgb(image_path_for(base / "image_2", frame))
                tiles.append(_tile(images[frame], objs["box"][i], side))
            tiles += [np.full((side, side, 3), 40, np.uint8)] * (per_row - len(tiles))
            label = np.full((side, 150, 3), 255, np.uint8)
            cv2.putText(label, CLASS_NAMES[cls], (6, 40), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (0, 0, 0), 1, cv2.LINE_AA)
            cv2.putText(label, title, (6, 70), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 180), 1,
                        cv2.LINE_AA)
            rows.append(np.concatenate([label, *tiles], axis=1))
        rows.append(np.full((6, 150 + per_row * side, 3), 255, np.uint8))
    return np.concatenate(rows, axis=0)


def realism_report(real_root: Path, synthetic_root: Path, out: Path, cache_dir: Path,
                   num_workers: int = 0) -> dict:
    """Measure both roots, write realism.json, realism.md and crops.png into `out`."""
    real_root, synthetic_root, out = Path(real_root), Path(synthetic_root), Path(out)
    real = label_objects(real_root, prepare_root(real_root, "labels", cache_dir, num_workers))
    syn = label_objects(synthetic_root, prepare_root(synthetic_root, "labels", cache_dir,
                                                     num_workers))
    detections = None
    if (split_root(synthetic_root) / "yolo").is_dir():
        detections = detection_objects(prepare_root(synthetic_root, "detections", cache_dir,
                                                    num_workers))
    report = compare(syn, real, detections)
    meta = {"real": str(real_root), "synthetic": str(synthetic_root),
            "distance": "LIDAR ground truth (prepare: band mean of velodyne x)",
            "ks_alpha": KS_ALPHA, "quantiles": list(QUANTILES),
            "angle_bins_deg": np.degrees(ANGLE_BINS).round(1).tolist()}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "realism.json", {"meta": meta, "classes": report})
    atomic_write_text(out / "realism.md", format_markdown(report, meta))
    picture = crops_picture([("synthetic", synthetic_root, syn), ("KITTI", real_root, real)])
    ok, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    with atomic_path(out / "crops.png") as tmp:
        tmp.write_bytes(png.tobytes())
    return report


def _synthetic_root(arg: str, cache_dir: Path | None, num_workers: int) -> Path:
    """A synthetic root folder as given, or a preset's root (generated when incomplete)."""
    path = Path(arg)
    if path.is_dir():
        return path
    from cdr.synthetic.__main__ import load_data_preset

    data = load_data_preset(arg, cache_dir)
    root = Path(data.root)
    ensure_dataset(root, data.synthetic, num_workers)
    return root


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cdr.synthetic.realism",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--real", required=True, help="a KITTI object root (holds training/)")
    parser.add_argument("--synthetic", default="synthetic_demo",
                        help="a synthetic root, or a preset of conf/data (generated when "
                        "incomplete; default synthetic_demo)")
    parser.add_argument("--out", required=True, help="folder for realism.json, .md, crops.png")
    parser.add_argument("--cache", help="folder of prepared tables (default: cache/ of the "
                        "checkout)")
    parser.add_argument("--workers", type=int, default=0, help="worker processes")
    args = parser.parse_args(argv)
    with one_line_errors():
        cache = Path(args.cache) if args.cache else None
        synthetic = _synthetic_root(args.synthetic, cache, args.workers)
        realism_report(Path(args.real), synthetic, Path(args.out),
                       cache or PROJECT_ROOT / "cache", args.workers)
        print(f"realism report: {Path(args.out) / 'realism.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
