"""Test metrics (docs/method.md §16, §18) as a torchmetrics Metric, so the
states synchronise across processes (DDP) by summation.

Per class MAE with counts (a class absent from the data is absent from the results, never a
0 or NaN in an average); weighted MAE = the plain MAE over all objects; unweighted MAE =
mean of the per-class MAEs of the present classes; MAE per distance bin [0,10) … [60,70)
(the authors' bins) and [70, 80]; AbsRel and RMSE. The Monodepth2 baseline gets the same on
the objects that have a baseline value, with CDR on those same objects beside it; the pinhole
priors (cdr.method.prior: training-split and KITTI heights) get the same on the same objects as CDR.
For WKLD,
σ in metres, the share of objects within 1σ and 2σ, and the Gaussian NLL."""

from __future__ import annotations

import math

import torch
from torchmetrics import Metric

from cdr.classes import CLASS_NAMES, NUM_CLASSES
from cdr.method.prior import PRIOR_NAMES

#: (lo, hi) in metres; the last bin is closed: [70, 80]
BINS: tuple[tuple[int, int], ...] = tuple((lo, lo + 10) for lo in range(0, 80, 10))


def bin_name(lo: int, hi: int) -> str:
    return f"{lo}-{hi}"


def distance_bin(target: torch.Tensor) -> torch.Tensor:
    """Bin index of each ground-truth distance; len(BINS) for distances beyond 80 m."""
    idx = torch.div(target, 10, rounding_mode="floor").long().clamp(min=0)
    idx = torch.where(target == 80, torch.full_like(idx, len(BINS) - 1), idx)  # [70, 80]
    return idx.clamp(max=len(BINS))


#: the error sets summed: CDR, the baseline, CDR on the objects that have a baseline, the priors
ERROR_SETS = ("cdr", "baseline", "common", *PRIOR_NAMES)
_SUMS = (("abs_cls", NUM_CLASSES), ("n_cls", NUM_CLASSES), ("abs_bin", len(BINS) + 1),
         ("n_bin", len(BINS) + 1), ("abs_rel", 1), ("sq", 1))


class DistanceMetrics(Metric):
    full_state_update = False
    higher_is_better = False

    def __init__(self, with_sigma: bool = False, **kwargs):
        super().__init__(**kwargs)
        self.with_sigma = with_sigma
        for name in ERROR_SETS:
            for key, size in _SUMS:
                self.add_state(f"{name}_{key}", torch.zeros(size, dtype=torch.float64),
                               dist_reduce_fx="sum")
        for key in ("sigma_sum", "within_1", "within_2", "nll_sum", "n_sigma"):
            self.add_state(key, torch.zeros(1, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, pred: torch.Tensor, target: torch.Tensor, cls: torch.Tensor,
               baseline: torch.Tensor | None = None, sigma: torch.Tensor | None = None,
               priors: dict[str, torch.Tensor] | None = None) -> None:
        """`priors`: {"prior": ..., "prior_kitti": ...} distances of the same objects."""
        pred, target = pred.double(), target.double()
        self._add("cdr", pred, target, cls)
        for name, prior in (priors or {}).items():
            if name not in PRIOR_NAMES:
                raise ValueError(f"priors: unknown {name!r}; expected {', '.join(PRIOR_NAMES)}")
            has = torch.isfinite(prior)
            self._add(name, prior.double()[has], target[has], cls[has])
        if baseline is not None:
            has = torch.isfinite(baseline)
            self._add("baseline", baseline.double()[has], target[has], cls[has])
            self._add("common", pred[has], target[has], cls[has])
        if sigma is not None and self.with_sigma:
            sigma = sigma.double()
            err = (pred - target).abs()
            self.sigma_sum += sigma.sum()
            self.within_1 += (err <= sigma).sum()
            self.within_2 += (err <= 2 * sigma).sum()
            self.nll_sum += (0.5 * torch.log(2 * math.pi * sigma.square())
                             + err.square() / (2 * sigma.square())).sum()
            self.n_sigma += len(sigma)

    def _state(self, name: str, key: str) -> torch.Tensor:
        return getattr(self, f"{name}_{key}")

    def _add(self, name: str, pred, target, cls) -> None:
        err = (pred - target).abs()
        ones = torch.ones_like(err)
        cls, b = cls.long(), distance_bin(target)
        self._state(name, "abs_cls").index_add_(0, cls, err)
        self._state(name, "n_cls").index_add_(0, cls, ones)
        self._state(name, "abs_bin").index_add_(0, b, err)
        self._state(name, "n_bin").index_add_(0, b, ones)
        self._state(name, "abs_rel").add_((err / target).sum())
        self._state(name, "sq").add_(err.square().sum())

    def _summary(self, name: str) -> dict:
        abs_cls, n_cls = self._state(name, "abs_cls"), self._state(name, "n_cls")
        abs_bin, n_bin = self._state(name, "abs_bin"), self._state(name, "n_bin")
        n = float(n_cls.sum())
        if n == 0:
            return {"n": 0}
        present = n_cls > 0
        per_class_mae = abs_cls[present] / n_cls[present]
        out = {
            "n": int(n),
            "mae_weighted": float(abs_cls.sum() / n),
            "mae_unweighted": float(per_class_mae.mean()),
            "abs_rel": float(self._state(name, "abs_rel") / n),
            "rmse": float(torch.sqrt(self._state(name, "sq") / n)),
            "per_class": {CLASS_NAMES[c]: {"mae": float(abs_cls[c] / n_cls[c]),
                                           "count": int(n_cls[c])}
                          for c in range(NUM_CLASSES) if n_cls[c] > 0},
            "per_bin": {bin_name(lo, hi): ({"mae": float(abs_bin[i] / n_bin[i]),
                                            "count": int(n_bin[i])} if n_bin[i] > 0
                                           else {"mae": None, "count": 0})
                        for i, (lo, hi) in enumerate(BINS)},
        }
        beyond = int(n_bin[len(BINS)])
        if beyond:
            out["beyond_80m"] = beyond
        return out

    def compute(self) -> dict:
        out = self._summary("cdr")
        baseline = self._summary("baseline")
        if baseline["n"]:
            baseline["cdr_on_same_objects"] = self._summary("common")
        out["baseline"] = baseline
        for name in PRIOR_NAMES:
            prior = self._summary(name)
            if prior["n"]:
                out[name] = prior
        if self.with_sigma and float(self.n_sigma) > 0:
            n = float(self.n_sigma)
            out["sigma"] = {"mean_m": float(self.sigma_sum / n),
                            "within_1sigma": float(self.within_1 / n),
                            "within_2sigma": float(self.within_2 / n),
                            "nll": float(self.nll_sum / n), "n": int(n)}
        return out


def metrics_from_rows(rows: dict[str, torch.Tensor], with_sigma: bool) -> dict:
    """Metrics of prediction rows (prediction, distance, cls, baseline, sigma tensors; prior,
    prior_kitti where present)."""
    # the rows are all there is (under DDP: gathered already), so no synchronisation
    metric = DistanceMetrics(with_sigma=with_sigma, sync_on_compute=False)
    metric.update(rows["prediction"], rows["distance"], rows["cls"], rows["baseline"],
                  rows["sigma"] if with_sigma else None,
                  priors={name: rows[name] for name in PRIOR_NAMES if name in rows})
    return metric.compute()


def scalars(results: dict, prefix: str) -> dict[str, float]:
    """Flat TensorBoard names of a results dict: `<prefix>/mae_weighted`,
    `<prefix>/mae/<class>`, `<prefix>/mae_bin/<lo>-<hi>`, `<prefix>/baseline/...`,
    `<prefix>/prior/...`, `<prefix>/prior_kitti/...`, `<prefix>/sigma/...`."""
    out: dict[str, float] = {}

    def add(d: dict, p: str) -> None:
        for key in ("mae_weighted", "mae_unweighted", "abs_rel", "rmse"):
            if key in d:
                out[f"{p}/{key}"] = d[key]
        for name, v in d.get("per_class", {}).items():
            out[f"{p}/mae/{name}"] = v["mae"]
        for name, v in d.get("per_bin", {}).items():
            if v["mae"] is not None:
                out[f"{p}/mae_bin/{name}"] = v["mae"]

    add(results, prefix)
    if results.get("baseline", {}).get("n"):
        add(results["baseline"], f"{prefix}/baseline")
        out[f"{prefix}/baseline/count"] = results["baseline"]["n"]
    for name in PRIOR_NAMES:
        if results.get(name, {}).get("n"):
            add(results[name], f"{prefix}/{name}")
    for key, value in results.get("sigma", {}).items():
        out[f"{prefix}/sigma/{key}"] = value
    return out
