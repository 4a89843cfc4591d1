"""realism.md: the report's statistics of both sides in one Markdown table per class."""

from __future__ import annotations

import math

from cdr.synthetic.realism.stats import KS_ALPHA


def _fmt(x, digits=2) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else \
        f"{x:.{digits}f}"


def format_markdown(report: dict, meta: dict) -> str:
    """realism.md of a report (`compare`'s) and its meta (the two roots)."""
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
        lines += _class_rows(entry)
        lines.append("")
    return "\n".join(lines)


def _class_rows(entry: dict) -> list[str]:
    """The table rows of one class whose both sides have objects."""
    syn, real = entry["synthetic"], entry["real"]
    lines = []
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
    return lines
