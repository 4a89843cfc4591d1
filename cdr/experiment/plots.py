"""The paper's figures (Figures 3-4): MAE per class and MAE per distance bin for each swept
setting, bars showing the spread over seeds, the reference series alongside (the Monodepth2
baseline, and the pinhole prior with training-split heights, cdr.method.prior), and the weighted and
unweighted average MAE of each series in the top-left corner.

Each plotting function returns the figure and the numbers it drew, so tests can assert on
what a reader sees rather than on the PNG."""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

BASELINE = "Monodepth2"
PRIOR = "pinhole prior"
#: how each reference series is drawn: grey, hatched, no error bars
REFERENCE_STYLE = {BASELINE: {"color": "0.6", "hatch": "//"},
                   PRIOR: {"color": "0.85", "hatch": "\\\\"}}


@dataclass
class Series:
    """One swept setting: per category (class or bin) the mean and spread over seeds."""
    name: str
    mean: dict[str, float]
    spread: dict[str, float]
    #: (mean, spread) of the weighted and of the unweighted MAE
    weighted: tuple[float, float]
    unweighted: tuple[float, float]
    n_runs: int = 1


def _average(value: tuple[float, float], series: Series, baseline: Series | None) -> str:
    """An average MAE of the corner text: mean ± spread over the runs. The baseline is one
    set of numbers and a series of one run has no spread (its legend says n=1): the mean
    alone; the prior's heights are fitted per run (seed), so it has one."""
    spread = series is not baseline and series.n_runs > 1
    return f"{value[0]:.2f}" + (f" ± {value[1]:.2f}" if spread else "")


def bar_plot(series: list[Series], categories: list[str], title: str, xlabel: str,
             baseline: Series | None = None, prior: Series | None = None):
    """Grouped bars: one group per category, one bar per series (+ the baseline and the prior,
    the reference series: hatched grey, no error bars).

    Returns (figure, drawn) with drawn = {series name: {category: value}} for the bars that
    were drawn (a category a series has no value for is left out, never drawn as 0)."""
    styles = {id(r): REFERENCE_STYLE[key] for r, key in ((baseline, BASELINE), (prior, PRIOR))
              if r is not None}
    everything = series + [r for r in (baseline, prior) if r is not None]
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(categories) + 2), 4.2))
    width = 0.8 / max(1, len(everything))
    drawn: dict[str, dict[str, float]] = {}
    for k, s in enumerate(everything):
        xs, heights, errs = [], [], []
        for i, cat in enumerate(categories):
            if cat in s.mean and np.isfinite(s.mean[cat]):
                xs.append(i + (k - (len(everything) - 1) / 2) * width)
                heights.append(s.mean[cat])
                errs.append(s.spread.get(cat, 0.0))
        style = styles.get(id(s))
        # a swept setting's bars are means over its runs: n in the legend
        ax.bar(xs, heights, width, yerr=None if style else errs, capsize=3,
               label=s.name if style else f"{s.name} (n={s.n_runs})", color=style["color"] if style else None,
               hatch=style["hatch"] if style else None, edgecolor="0.3" if style else None)
        drawn[s.name] = dict(zip([c for c in categories if c in s.mean
                                  and np.isfinite(s.mean[c])], heights))
    ax.set_xticks(range(len(categories)), categories, rotation=30 if len(categories) > 6 else 0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("MAE (m)")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    lines = [f"{s.name}: weighted {_average(s.weighted, s, baseline)}, "
             f"unweighted {_average(s.unweighted, s, baseline)}" for s in everything]
    ax.text(0.01, 0.99, "\n".join(lines), transform=ax.transAxes, va="top", ha="left",
            fontsize=8, family="monospace",
            bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.8})
    ax.margins(y=0.05)
    top = max([v for d in drawn.values() for v in d.values()] + [1.0])
    ax.set_ylim(0, top * (1.35 + 0.08 * len(everything)))  # room for the corner text
    fig.tight_layout()
    return fig, drawn


@dataclass
class CurvePoint:
    """One size of a learning curve: training objects, and the weighted and unweighted MAE
    (mean, spread) over its runs. `label` names the size on the x axis: the size that was
    asked for (`sampling.train_objects=3000`), which whole frames round to a few objects
    fewer or more (2999); None: the number of objects."""
    objects: float
    weighted: tuple[float, float]
    unweighted: tuple[float, float]
    n_runs: int
    label: str | None = None

    @property
    def tick(self) -> str:
        return self.label if self.label is not None else f"{self.objects:.0f}"


def curve_plot(lines: dict[str, list[CurvePoint]], title: str, baseline: Series | None = None,
               prior: Series | None = None, kinds: tuple[str, ...] = ("weighted", "unweighted"),
               top: float | None = None):
    """MAE against the number of training objects (log axis), one line per entry of `lines`
    and MAE kind ("weighted", "unweighted"): mean ± spread over runs, n beside each point;
    the references as flat lines. `top`: the y axis ends there, and a point above it is
    written at the top edge with its value (one failed run must not flatten every other
    line). Returns (figure, drawn) with drawn = {line name: [(x, y), ...]}, a line named
    "<name> <kind>"."""
    lines = {name: sorted(points, key=lambda p: p.objects) for name, points in lines.items()}
    ticks = {p.objects: p.tick for points in lines.values() for p in points}
    xs = sorted(ticks)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    drawn: dict[str, list[tuple[float, float]]] = {}
    for name, points in lines.items():
        for kind, marker in zip(kinds, ("o", "s")):
            ys = [getattr(p, kind)[0] for p in points]
            ax.errorbar([p.objects for p in points], ys,
                        yerr=[getattr(p, kind)[1] for p in points], marker=marker, capsize=3,
                        label=f"{name}, {kind}")
            drawn[f"{name} {kind}"] = [(p.objects, y) for p, y in zip(points, ys)]
        for p in points:
            value = getattr(p, kinds[0])[0]
            if top is not None and value > top:
                ax.annotate(f"{name}: {value:.2f} ± {getattr(p, kinds[0])[1]:.2f} (n={p.n_runs}), "
                            "off the axis", (p.objects, top), textcoords="offset points",
                            xytext=(4, -10), fontsize=7)
                continue
            ax.annotate(f"n={p.n_runs}", (p.objects, value), textcoords="offset points",
                        xytext=(4, 6), fontsize=7)
    for ref, colour in ((baseline, "0.45"), (prior, "0.7")):
        if ref is None:
            continue
        for kind, dash in zip(kinds, ("-", "--")):
            value = getattr(ref, kind)[0]
            ax.axhline(value, color=colour, linestyle=dash, label=f"{ref.name}, {kind}")
            drawn[f"{ref.name} {kind}"] = [(x, value) for x in xs]
    if top is not None:
        ax.set_ylim(0, top)
    ax.set_xscale("log")
    ax.set_xticks(xs, [ticks[x] for x in xs], rotation=30)
    ax.minorticks_off()
    ax.set_xlabel("training objects")
    ax.set_ylabel("MAE (m)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig, drawn
