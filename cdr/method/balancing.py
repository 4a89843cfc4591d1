"""Train/valid splits and class balancing of the training pool (docs/method.md §9–§11, "Losses" for the class-weight counts, and "Where the two protocols
differ"). Pure functions of class labels, groups and seeds; the crops enter only through the
near-miss scorer. The DataModule calls `balance_pool` once per run.

Flows (majority_size = 7000, oversample_factor = 2 in the paper):

- [authors] (`protocol.split=authors`): downsample the cars of the whole pool to
  majority_size (random, seeded by `seed`; or the top near-miss scores against all minority
  originals of the pool), oversample every minority class to oversample_factor × its count,
  then fold 0 of an unshuffled 5-fold StratifiedKFold over that resampled list — copies of
  one object can land in train and in valid, as in the authors' `experiment.py`.
- [clean] (`protocol.split=clean`): split the pool first by group (drive or frame), greedy
  and stratified, seeded by `split_seed` alone (repeats keep the split); then keep 80 % of
  majority_size cars from the train side and 20 % from the valid side (or all there are);
  near-miss ranks each side's cars against the train-split minority originals. Minorities
  are oversampled in train only; valid holds originals only.
- `none`: no down- or oversampling, the same splits.

Class-weight counts: [authors] the pool before random downsampling (after it for
near-miss), before oversampling; [clean] the train split after downsampling, before
oversampling."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cdr.classes import MAJORITY_CLASS, NUM_CLASSES
from cdr.errors import check_choice
from cdr.method.near_miss import NEAR_MISS_KN, NEAR_MISS_STRATEGIES
from cdr.method.protocol import PROTOCOL_CHOICES

log = logging.getLogger(__name__)

STRATEGIES = ("rnd", "nm1", "nm2", "none")
SPLITS = PROTOCOL_CHOICES["split"]
OVERSAMPLING = PROTOCOL_CHOICES["oversample"]
WEIGHT_COUNTS = PROTOCOL_CHOICES["weight_counts"]
#: (car rows, minority rows, "nm1" | "nm2") -> one score per car; the highest are kept
NearMissFn = Callable[[np.ndarray, np.ndarray, str], np.ndarray]


@dataclass(frozen=True)
class SamplingSpec:
    """The first ablation axis (conf/sampling/*.yaml)."""
    strategy: str = "rnd"
    #: cars kept over train + valid (docs/method.md: 7000)
    majority_size: int = 7000
    #: every minority class is oversampled to this many times its count
    oversample_factor: int = 2
    #: near-miss neighbours per car
    kn: int = NEAR_MISS_KN
    valid_fraction: float = 0.2
    #: learning curves: train on this many of the train split's objects (whole groups, drawn
    #: by the split seed, so smaller sets lie inside larger ones); None: all of them
    train_objects: int | None = None

    def __post_init__(self):
        check_choice("sampling.strategy", self.strategy, STRATEGIES)
        if self.majority_size < 0:
            raise ValueError(f"sampling.majority_size: must be >= 0, got {self.majority_size}")
        if self.oversample_factor < 1:
            raise ValueError(f"sampling.oversample_factor: must be >= 1, got "
                             f"{self.oversample_factor}")
        if self.kn < 1:
            raise ValueError(f"sampling.kn: must be >= 1, got {self.kn}")
        if self.train_objects is not None and self.train_objects < 1:
            raise ValueError(f"sampling.train_objects: must be >= 1 or null, got "
                             f"{self.train_objects}")

    @classmethod
    def from_dict(cls, values) -> SamplingSpec:
        """From a mapping holding every field, e.g. the `sampling` config node."""
        return cls(strategy=values["strategy"], majority_size=int(values["majority_size"]),
                   oversample_factor=int(values["oversample_factor"]), kn=int(values["kn"]),
                   valid_fraction=float(values["valid_fraction"]),
                   train_objects=None if values.get("train_objects") is None
                   else int(values["train_objects"]))


def _class_counts(cls: np.ndarray) -> np.ndarray:
    return np.bincount(cls, minlength=NUM_CLASSES).astype(np.int64)


# ----------------------------------------------------------------------------------------------
# Splits


def split_authors(cls, n_splits: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Fold 0 of scikit-learn's `StratifiedKFold(n_splits)` without shuffle over the label
    sequence `cls`: (train positions, valid positions) into the sequence, ascending.

    scikit-learn numbers the classes by first appearance, deals the labels sorted that way
    round-robin onto the folds (so class k gets the multiples of n_splits inside its block of
    the sorted list), and gives each fold of class k a consecutive run of class k's members
    in sequence order; fold 0 takes the first run."""
    cls = np.asarray(cls)
    if cls.ndim != 1 or not len(cls):
        raise ValueError("protocol.split=authors needs a non-empty 1-D label sequence")
    _, first_seen, label_of = np.unique(cls, return_index=True, return_inverse=True)
    appearance_rank = np.argsort(np.argsort(first_seen))
    encoded = appearance_rank[label_of.ravel()]
    counts = np.bincount(encoded)
    if np.all(counts < n_splits):
        raise ValueError(f"protocol.split=authors: n_splits={n_splits} is more than the "
                         f"members of every class ({counts.tolist()})")
    block_end = np.cumsum(counts)
    block_start = block_end - counts
    # multiples of n_splits in [start, end): ceil(end / n) − ceil(start / n)
    fold0_size = -(-block_end // n_splits) - -(-block_start // n_splits)
    by_class = np.argsort(encoded, kind="stable")
    rank_in_class = np.empty(len(cls), dtype=np.int64)
    rank_in_class[by_class] = np.arange(len(cls)) - block_start[encoded[by_class]]
    valid = rank_in_class < fold0_size[encoded]
    return np.flatnonzero(~valid), np.flatnonzero(valid)


def split_clean(groups, cls, valid_fraction: float = 0.2, split_seed: int = 0
                ) -> tuple[np.ndarray, np.ndarray, dict]:
    """Greedy group-stratified train/valid split: whole groups (drives or frames) go to one
    side, so no object, copy, frame or drive is on both. Returns (train_mask, valid_mask,
    report) over the pool rows.

    The error of a side is Σ_k ((count_k − target_k) / pool_k)², the targets being
    valid_fraction and 1 − valid_fraction of the pool's count of each class: relative to the
    pool count, so that rare classes count as much as cars. Groups are visited largest first
    (ties in an order shuffled by `split_seed`), each going to the side where it raises the
    two sides' error least (a tie goes to train); then single groups move across while a
    move lowers the error (the best move first, the lowest index on ties) — greedy alone can
    leave a side short of a class that only a smaller group would have fixed. The report
    gives the class counts and shares reached."""
    cls = np.asarray(cls, dtype=np.int64)
    groups = np.asarray(groups)
    if groups.shape != cls.shape:
        raise ValueError(f"protocol.split=clean: {len(groups)} groups for {len(cls)} objects")
    if not 0 < valid_fraction < 1:
        raise ValueError(f"sampling.valid_fraction must be in (0, 1); got {valid_fraction}")
    group_names, group_of = np.unique(groups, return_inverse=True)
    group_of = group_of.ravel()
    if len(group_names) < 2:
        raise ValueError(f"protocol.split=clean needs at least 2 groups (drives or frames); "
                         f"got {len(group_names)}")
    group_counts = np.zeros((len(group_names), NUM_CLASSES), dtype=np.int64)
    np.add.at(group_counts, (group_of, cls), 1)
    pool = group_counts.sum(axis=0)
    target = np.stack([(1 - valid_fraction) * pool, valid_fraction * pool])  # train, valid
    weight = 1.0 / np.maximum(pool, 1) ** 2

    shuffled = np.random.default_rng(split_seed).permutation(len(group_names))
    visit = shuffled[np.argsort(-group_counts[shuffled].sum(axis=1), kind="stable")]
    filled = np.zeros((2, NUM_CLASSES))
    side_of_group = np.zeros(len(group_names), dtype=np.int64)
    for g in visit:
        c = group_counts[g]
        gain = ((filled + c - target) ** 2 - (filled - target) ** 2) @ weight
        side = int(gain[1] < gain[0])
        filled[side] += c
        side_of_group[g] = side
    # with every group placed, train = pool − valid: the error is a function of valid alone
    valid = filled[1]
    for _ in range(len(group_names)):  # each move lowers the error; the bound is a safeguard
        moved = valid + np.where(side_of_group == 1, -1, 1)[:, None] * group_counts
        change = ((moved - target[1]) ** 2 - (valid - target[1]) ** 2) @ weight
        g = int(np.argmin(change))
        if change[g] >= -1e-12:
            break
        valid = moved[g]
        side_of_group[g] = 1 - side_of_group[g]
    valid_mask = side_of_group[group_of] == 1
    train_mask = ~valid_mask
    report = _split_report(cls, train_mask, valid_mask, valid_fraction)
    report.update(split_seed=int(split_seed),
                  groups={"pool": len(group_names), "train": int((side_of_group == 0).sum()),
                          "valid": int((side_of_group == 1).sum())})
    log.info("clean split (seed %d): valid share per class %s (target %.2f)", split_seed,
             report["valid_fraction_reached"], valid_fraction)
    return train_mask, valid_mask, report


def _split_report(cls: np.ndarray, train_mask: np.ndarray, valid_mask: np.ndarray,
                  valid_fraction: float) -> dict:
    counts = {"pool": _class_counts(cls), "train": _class_counts(cls[train_mask]),
              "valid": _class_counts(cls[valid_mask])}
    shares = {side: (c / max(c.sum(), 1)).round(4).tolist() for side, c in counts.items()}
    reached = [round(float(v / p), 4) if p else None
               for v, p in zip(counts["valid"], counts["pool"])]
    return {"valid_fraction": valid_fraction,
            "counts": {side: c.tolist() for side, c in counts.items()},
            "share": shares, "valid_fraction_reached": reached}


# ----------------------------------------------------------------------------------------------
# Resampling


def random_downsample(rows: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """`size` of `rows` drawn without replacement, in draw order; all of them (in their order)
    when there are no more."""
    if size >= len(rows):
        return rows
    return rng.choice(rows, size=size, replace=False)


def top_scored(rows: np.ndarray, scores: np.ndarray, size: int) -> np.ndarray:
    """The `size` rows with the highest scores, highest first; ties keep the order of `rows`."""
    scores = np.asarray(scores)
    if scores.shape != rows.shape:
        raise ValueError(f"near-miss returned {scores.shape} scores for {len(rows)} cars")
    return rows[np.argsort(-scores, kind="stable")[:size]]


def oversample_minority(rows: np.ndarray, cls: np.ndarray, factor: int, mode: str,
                        rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Every minority class among `rows` to `factor` × its count: per class (ascending), its
    originals in order, then (factor − 1) × count extra rows — [authors] "random": drawn with
    replacement from the class's originals (the authors' `preprocess_idxs`); [clean] "copy":
    every original repeated factor − 1 times. Returns (rows, is_copy)."""
    parts, copies = [], []
    for c in np.unique(cls[rows]):
        if c == MAJORITY_CLASS:
            continue
        originals = rows[cls[rows] == c]
        n_extra = (factor - 1) * len(originals)
        extra = (np.tile(originals, factor - 1) if mode == "copy"
                 else rng.choice(originals, size=n_extra, replace=True))
        parts += [originals, extra]
        copies += [np.zeros(len(originals), bool), np.ones(n_extra, bool)]
    if not parts:
        return np.empty(0, np.int64), np.empty(0, bool)
    return np.concatenate(parts).astype(np.int64), np.concatenate(copies)


@dataclass
class BalancedSplit:
    """The outcome of `balance_pool`. Rows index the pool given to it; `train` repeats a row
    for each oversampled copy."""
    train: np.ndarray
    train_is_copy: np.ndarray
    valid: np.ndarray
    #: [authors] oversampled draws can land in valid; [clean] never
    valid_is_copy: np.ndarray
    #: (NUM_CLASSES,) the class counts the class weights are computed from (docs/method.md §14, §15)
    weight_counts: np.ndarray
    report: dict


def balance_pool(cls, groups=None, *, strategy: str, split: str, oversample: str,
                 weight_counts: str, majority_size: int = SamplingSpec.majority_size,
                 oversample_factor: int = SamplingSpec.oversample_factor,
                 valid_fraction: float = SamplingSpec.valid_fraction, seed: int = 0,
                 split_seed: int = 0, near_miss: NearMissFn | None = None,
                 train_objects: int | None = None) -> BalancedSplit:
    """Train/valid rows of the pool for one run.

    cls: (N,) class ids of the pool (train + valid, never test); groups: (N,) drive or frame
    of each object (needed for `split="clean"`). `seed` draws the random downsampling and
    oversampling (a repeat's seed); `split_seed` the clean split alone. `near_miss` scores
    car rows against minority rows for nm1/nm2 (`NearMissScorer`). `train_objects` keeps
    that many of the clean split's train objects (`train_subset`) before resampling; the
    valid side stays whole, so every size of a learning curve is validated alike."""
    check_choice("sampling.strategy", strategy, STRATEGIES)
    check_choice("protocol.split", split, SPLITS)
    check_choice("protocol.oversample", oversample, OVERSAMPLING)
    check_choice("protocol.weight_counts", weight_counts, WEIGHT_COUNTS)
    if int(majority_size) != majority_size or majority_size < 0:
        raise ValueError(f"sampling.majority_size must be an integer >= 0; got {majority_size}")
    if int(oversample_factor) != oversample_factor or oversample_factor < 1:
        raise ValueError(f"sampling.oversample_factor must be an integer >= 1; "
                         f"got {oversample_factor}")
    if not 0 < valid_fraction < 1:
        raise ValueError(f"sampling.valid_fraction must be in (0, 1); got {valid_fraction}")
    if split == "authors" and not np.isclose(round(1 / valid_fraction) * valid_fraction, 1):
        raise ValueError(f"protocol.split=authors needs sampling.valid_fraction = 1/k "
                         f"(k-fold); got {valid_fraction}")
    if train_objects is not None and split != "clean":
        raise ValueError("sampling.train_objects needs protocol.split=clean (the authors' "
                         "split resamples before it splits)")
    if strategy in NEAR_MISS_STRATEGIES and near_miss is None:
        raise ValueError(f"sampling.strategy={strategy} needs a near-miss scorer")
    cls = np.asarray(cls, dtype=np.int64)
    if cls.ndim != 1 or (len(cls) and (cls.min() < 0 or cls.max() >= NUM_CLASSES)):
        raise ValueError(f"class ids must be a 1-D sequence in 0..{NUM_CLASSES - 1}")
    resample = _Resampler(cls, strategy, oversample, int(oversample_factor), near_miss,
                          np.random.default_rng(seed))
    if split == "authors":
        out = _balance_authors(resample, int(majority_size), valid_fraction)
    else:
        if groups is None:
            raise ValueError("protocol.split=clean needs the group (drive or frame) of "
                             "every object")
        out = _balance_clean(resample, groups, int(majority_size), valid_fraction, split_seed,
                             train_objects)
    counts = _weight_counts(resample, out, weight_counts)
    train, train_is_copy, valid, valid_is_copy = (out.train, out.train_is_copy, out.valid,
                                                  out.valid_is_copy)
    report = out.report
    report.update(strategy=strategy, protocol={"split": split, "oversample": oversample,
                                               "weight_counts": weight_counts},
                  majority_size=int(majority_size), oversample_factor=int(oversample_factor),
                  seed=int(seed),
                  counts={"train": _class_counts(cls[train]).tolist(),
                          "train_copies": _class_counts(cls[train[train_is_copy]]).tolist(),
                          "valid": _class_counts(cls[valid]).tolist(),
                          "valid_copies": _class_counts(cls[valid[valid_is_copy]]).tolist(),
                          "weights_from": counts.tolist()})
    log.info("balancing %s (%s split): train %s, valid %s", strategy, split,
             report["counts"]["train"], report["counts"]["valid"])
    return BalancedSplit(train=train.astype(np.int64), train_is_copy=train_is_copy,
                         valid=valid.astype(np.int64), valid_is_copy=valid_is_copy,
                         weight_counts=counts, report=report)


@dataclass
class _Resampler:
    """The down- and oversampling of one run: its strategy, near-miss scorer and the one
    generator every random draw comes from (so the order of the calls fixes the draws)."""
    cls: np.ndarray
    strategy: str
    oversample: str
    factor: int
    near_miss: NearMissFn | None
    rng: np.random.Generator

    @property
    def rows(self) -> np.ndarray:
        return np.arange(len(self.cls))

    @property
    def is_car(self) -> np.ndarray:
        return self.cls == MAJORITY_CLASS

    def scores(self, cars: np.ndarray, minority: np.ndarray, where: str) -> np.ndarray | None:
        """Near-miss scores of `cars` against `minority`; None for the other strategies."""
        if self.strategy not in NEAR_MISS_STRATEGIES:
            return None
        if not len(minority):
            raise ValueError(f"sampling.strategy={self.strategy} needs minority objects in "
                             f"{where}; there are none")
        return np.asarray(self.near_miss(cars, minority, self.strategy))

    def keep_cars(self, cars: np.ndarray, size: int, scores: np.ndarray | None) -> np.ndarray:
        if self.strategy == "rnd":
            return random_downsample(cars, size, self.rng)
        return top_scored(cars, scores, size)

    def oversample_minority(self, minority: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return oversample_minority(minority, self.cls, self.factor, self.oversample, self.rng)


@dataclass
class _Sides:
    train: np.ndarray
    train_is_copy: np.ndarray
    valid: np.ndarray
    valid_is_copy: np.ndarray
    #: the cars kept by downsampling (train and valid)
    kept_cars: np.ndarray
    report: dict


def _balance_authors(r: _Resampler, majority_size: int, valid_fraction: float) -> _Sides:
    """[authors] resample the whole pool, then fold 0 of a stratified k-fold over it."""
    rows, cls = r.rows, r.cls
    pool_cars, pool_minority = rows[r.is_car], rows[~r.is_car]
    if r.strategy == "none":
        kept_cars, sequence, is_copy = pool_cars, rows, np.zeros(len(rows), bool)
    else:
        kept_cars = r.keep_cars(pool_cars, majority_size,
                                r.scores(pool_cars, pool_minority, "the pool"))
        minority, minority_copy = r.oversample_minority(pool_minority)
        sequence = np.concatenate([kept_cars, minority])
        is_copy = np.concatenate([np.zeros(len(kept_cars), bool), minority_copy])
    train_pos, valid_pos = split_authors(cls[sequence], round(1 / valid_fraction))
    train, valid = sequence[train_pos], sequence[valid_pos]
    # the authors' defect, made visible: objects with rows on both sides
    report = {"objects_in_train_and_valid": int(len(np.intersect1d(train, valid)))}
    return _Sides(train, is_copy[train_pos], valid, is_copy[valid_pos], kept_cars, report)


def train_subset(groups, train_mask: np.ndarray, size: int, split_seed: int) -> np.ndarray:
    """The train-side objects of a learning-curve point: whole groups of the train side, in
    an order shuffled by `split_seed`, as many as keep the total at or below `size` (at least
    one group). The order is the same for every size, so a smaller set lies inside a larger."""
    groups = np.asarray(groups)
    if size > int(train_mask.sum()):
        raise ValueError(f"sampling.train_objects: {size} is more than the train split's "
                         f"{int(train_mask.sum())} objects (null: all of them)")
    names, counts = np.unique(groups[train_mask], return_counts=True)
    order = np.random.default_rng(split_seed).permutation(len(names))
    taken = max(1, int(np.searchsorted(np.cumsum(counts[order]), size, side="right")))
    return train_mask & np.isin(groups, names[order[:taken]])


def _balance_clean(r: _Resampler, groups, majority_size: int, valid_fraction: float,
                   split_seed: int, train_objects: int | None = None) -> _Sides:
    """[clean] split by group first, then downsample each side and oversample train only."""
    rows, is_car = r.rows, r.is_car
    train_mask, valid_mask, split_report = split_clean(groups, r.cls, valid_fraction,
                                                       split_seed)
    if train_objects is not None:
        train_mask = train_subset(groups, train_mask, train_objects, split_seed)
        split_report["train_objects"] = int(train_mask.sum())
    train_cars, valid_cars = rows[train_mask & is_car], rows[valid_mask & is_car]
    train_minority, valid_minority = rows[train_mask & ~is_car], rows[valid_mask & ~is_car]
    if r.strategy == "none":
        kept_train, kept_valid = train_cars, valid_cars
        minority, minority_copy = train_minority, np.zeros(len(train_minority), bool)
    else:
        n_valid_cars = round(valid_fraction * majority_size)
        # one scoring pass for both sides, against the train-split minority set
        both = r.scores(np.concatenate([train_cars, valid_cars]), train_minority,
                        "the train split")
        scores = ((None, None) if both is None
                  else (both[:len(train_cars)], both[len(train_cars):]))
        kept_train = np.sort(r.keep_cars(train_cars, majority_size - n_valid_cars, scores[0]))
        kept_valid = np.sort(r.keep_cars(valid_cars, n_valid_cars, scores[1]))
        minority, minority_copy = r.oversample_minority(train_minority)
    valid = np.concatenate([kept_valid, valid_minority])
    return _Sides(train=np.concatenate([kept_train, minority]),
                  train_is_copy=np.concatenate([np.zeros(len(kept_train), bool), minority_copy]),
                  valid=valid, valid_is_copy=np.zeros(len(valid), bool),
                  kept_cars=np.concatenate([kept_train, kept_valid]),
                  report={"split": split_report})


def _weight_counts(r: _Resampler, sides: _Sides, weight_counts: str) -> np.ndarray:
    """The class counts the class weights come from (docs/method.md §15)."""
    if weight_counts == "authors":
        # before random downsampling; after near-miss downsampling; never oversampled
        counted = sides.kept_cars if r.strategy in NEAR_MISS_STRATEGIES else r.rows[r.is_car]
        return _class_counts(r.cls[counted]) + _class_counts(r.cls[~r.is_car])
    return _class_counts(r.cls[sides.train[~sides.train_is_copy]])
