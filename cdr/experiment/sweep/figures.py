"""A sweep's figures, each written as a PNG into the sweep folder and as an image of its
TensorBoard log (tensorboard/): the MAE per class and per distance bin, and the learning
curve."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from cdr.experiment.plots import PRIOR, CurvePoint, Series, bar_plot, curve_plot
from cdr.experiment.sweep.aggregate import Breakdown
from cdr.io import atomic_path

#: the bar figure of each breakdown: title, x-axis label, file name
BAR_FIGURES = {"class": ("MAE per class", "class", "classwise.png"),
               "bin": ("MAE per distance bin", "distance (m)", "distancewise.png")}
DPI = 120


def save_figure(folder: Path, name: str, fig) -> Path:
    """`fig` as `folder`/`name` (PNG) and as TensorBoard image sweep/<stem>; closes it."""
    path = folder / name
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    # imported here: only a sweep that writes figures needs TensorBoard
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(folder / "tensorboard")) as writer:
        writer.add_figure(f"sweep/{path.stem}", fig, close=True)
    return path


def draw_breakdown(folder: Path, breakdown: Breakdown) -> Path:
    """The bar figure of a breakdown: its series, the baseline and the prior with training
    heights (named PRIOR); records the bars drawn in `breakdown.drawn`."""
    title, xlabel, name = BAR_FIGURES[breakdown.kind]
    prior = breakdown.priors.get("prior")
    fig, breakdown.drawn = bar_plot(breakdown.series, breakdown.categories, title, xlabel,
                                    breakdown.baseline,
                                    None if prior is None else replace(prior, name=PRIOR))
    return save_figure(folder, name, fig)


def draw_learning_curve(folder: Path, points: list[CurvePoint], baseline: Series | None,
                        prior: Series | None) -> Path:
    """learning_curve.png: MAE against the training objects, the references flat."""
    fig, _ = curve_plot({"CDR": points}, "MAE against training objects", baseline, prior)
    return save_figure(folder, "learning_curve.png", fig)
