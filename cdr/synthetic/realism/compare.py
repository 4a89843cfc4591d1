"""One side's summary of the objects of one class, and the two sides side by side with the
Kolmogorov-Smirnov statistics between them."""

from __future__ import annotations

import numpy as np

from cdr.classes import CLASS_NAMES
from cdr.synthetic.realism.objects import implied_height
from cdr.synthetic.realism.stats import ANGLE_BINS, ks_critical, ks_statistic, moments, quantiles

#: the report's entry over the objects of every class
ALL = "all"
#: the samples compared by the KS test, per object
KS_KEYS = {"aspect_ratio": lambda o: o["w_box"] / o["h_box"], "distance_m": lambda o: o["distance"],
           "box_height_px": lambda o: o["h_box"], "box_width_px": lambda o: o["w_box"],
           "implied_height_labels": implied_height, "rms_contrast": lambda o: o["rms_contrast"],
           "edge_density": lambda o: o["edge_density"]}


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
        "dimensions": {k: moments(labels[k]) for k in ("h", "w", "l")},
        "implied_height_labels": moments(implied_height(labels)),
        "box_width_px": quantiles(labels["w_box"]), "box_height_px": quantiles(labels["h_box"]),
        "aspect_ratio": quantiles(aspect), "distance_m": quantiles(labels["distance"]),
        "truncated_share": float(np.mean(labels["truncated"] > 0)),
        "occlusion_shares": [float(np.mean(occluded == k)) for k in range(4)],
        "alpha_histogram": np.histogram(labels["alpha"], ANGLE_BINS)[0].tolist(),
        "rotation_y_histogram": np.histogram(labels["rotation_y"], ANGLE_BINS)[0].tolist(),
        "mean_rgb": labels["mean_rgb"].mean(axis=0).tolist(),
        "sd_rgb": labels["sd_rgb"].mean(axis=0).tolist(),
        "rms_contrast": moments(labels["rms_contrast"]),
        "edge_density": moments(labels["edge_density"]),
    })
    if detections is not None and len(detections["cls"]):
        out["implied_height_detections"] = moments(implied_height(detections))
    return out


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
