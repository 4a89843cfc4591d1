"""Splits, down/oversampling, near-miss and class-weight counts of both protocols (docs/method.md §9–§11, "Where the two protocols differ")."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from cdr.classes import MAJORITY_CLASS, NUM_CLASSES
from cdr.method import balancing, near_miss
from cdr.method.balancing import balance_pool, split_authors, split_clean
from cdr.method.near_miss import NearMissScorer
from cdr.method.ssim import ssim_wang

CAR = MAJORITY_CLASS
CLEAN = dict(split="clean", oversample="copy", weight_counts="clean")
AUTHORS = dict(split="authors", oversample="random", weight_counts="authors")


def synthetic_pool(n_frames: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Frames of 1..11 objects with the paper's class mix (docs/method.md §2: ~89 % cars)."""
    rng = np.random.default_rng(seed)
    mix = np.array([1413, 589, 29500, 123, 234, 38, 1072], float)
    groups = np.repeat(np.arange(n_frames), rng.integers(1, 12, n_frames))
    return rng.choice(NUM_CLASSES, size=len(groups), p=mix / mix.sum()), groups


def counts(cls: np.ndarray) -> np.ndarray:
    return np.bincount(cls, minlength=NUM_CLASSES)


# ----------------------------------------------------------------------------------------------
# split_authors: fold 0 of StratifiedKFold(5), no shuffle


@pytest.mark.parametrize("cls, valid", [
    # classes by first appearance: car (7 members), person (2), bicycle (1); sorted that way
    # the labels fill positions 0-6, 7-8, 9; fold 0 gets positions 0 and 5, both cars, so
    # valid = the first two cars in the sequence: positions 0 and 1.
    ([2, 2, 0, 2, 0, 2, 2, 1, 2, 2], [0, 1]),
    # by appearance: person (3: positions 0-2), car (7: 3-9), bicycle (2: 10-11); fold 0 gets
    # 0, 5, 10: one of each class, the first of each in the sequence: positions 0, 1, 4.
    ([0, 2, 2, 2, 1, 2, 0, 2, 1, 0, 2, 2], [0, 1, 4]),
])
def test_split_authors_by_hand(cls, valid):
    train_pos, valid_pos = split_authors(cls)
    assert valid_pos.tolist() == valid
    assert sorted(train_pos.tolist() + valid_pos.tolist()) == list(range(len(cls)))


def test_split_authors_needs_enough_members():
    with pytest.raises(ValueError, match="protocol.split=authors"):
        split_authors([0, 0, 1, 1, 2])


# ----------------------------------------------------------------------------------------------
# split_clean: greedy group-stratified


@pytest.mark.parametrize("group_classes, valid_groups", [
    # cars (2) and persons (0); pool 10 cars, 5 persons; targets train (8, 4), valid (2, 1);
    # error weights 1/10² (car), 1/5² (person). A group c moved to side s changes the error by
    # Σ w·c·(c + 2(filled − target)). Visited largest first:
    #   G1 (5 cars):       train 0.01·5·(5−16) = −0.55, valid 0.01·5·(5−4) = 0.05 -> train
    #   G2 (2 cars, 2 p.): train −0.08 − 0.48 = −0.56, valid −0.04 + 0 = −0.04   -> train
    #   G3 (1 car, 2 p.):  train −0.01 − 0.16 = −0.17, valid −0.03 + 0 = −0.03   -> train
    #   G4 (2 cars):       train 0.01·2·2 = 0.04, valid 0.01·2·(2−4) = −0.04    -> valid
    #   G5 (1 person):     train 0.04·1 = 0.04, valid 0.04·(1−2) = −0.04        -> valid
    ({"G1": [2] * 5, "G2": [2, 2, 0, 0], "G3": [2, 0, 0], "G4": [2, 2], "G5": [0]},
     {"G4", "G5"}),
    # 20 cars, 5 persons: targets train (16, 4), valid (4, 1); weights 1/400, 1/25.
    #   H1 (10 cars):      train 0.025·(10−32) = −0.55, valid 0.025·(10−8) = 0.05  -> train
    #   H2 (6 cars):       train 0.015·(6−12) = −0.09, valid 0.015·(6−8) = −0.03  -> train
    #   H3 (3 cars, 1 p.): train 0.0225 − 0.28, valid −0.0375 − 0.04              -> train
    #   H4 (1 car, 2 p.):  train 0.0175 − 0.32, valid −0.0175 + 0                 -> train
    #   H5 (2 persons):    train 0.08·(2−2) = 0, valid 0.08·(2−2) = 0: a tie       -> train
    # Valid is empty (error 16/400 + 1/25 = 0.08). Moves to valid change the error by
    # H1 +0.05, H2 −0.03, H3 −0.0775 (valid (3, 1): 1/400), H4 −0.0175, H5 0: H3 moves;
    # from valid (3, 1) every move raises the error, so valid = {H3}.
    ({"H1": [2] * 10, "H2": [2] * 6, "H3": [2, 2, 2, 0], "H4": [2, 0, 0], "H5": [0, 0]},
     {"H3"}),
    # 13 cars, 5 persons: targets train (10.4, 4), valid (2.6, 1); weights 1/169, 1/25.
    #   B (7 cars):        train 7/169·(7−20.8) = −0.572, valid 7/169·(7−5.2) = 0.075 -> train
    #   A (5 cars):        train 5/169·(5−6.8) = −0.053, valid 5/169·(5−5.2) = −0.006 -> train
    #   C (1 car, 3 p.):   train 0.025 − 0.6, valid −0.025 + 0.12                  -> train
    #   D (2 persons):     train 0, valid 0: a tie                                  -> train
    # From valid (0, 0) (error 0.08) the moves change it by B +0.075, A −0.006,
    # C +0.095, D 0: A moves; from (5, 0) none lowers it. Unweighted errors would pick C.
    ({"A": [2] * 5, "B": [2] * 7, "C": [2, 0, 0, 0], "D": [0, 0]}, {"A"}),
])
def test_split_clean_by_hand(group_classes, valid_groups):
    groups = np.array([g for g, members in group_classes.items() for _ in members])
    cls = np.array([c for members in group_classes.values() for c in members])
    order = np.random.default_rng(0).permutation(len(cls))  # row order must not matter
    train_mask, valid_mask, report = split_clean(groups[order], cls[order], split_seed=3)
    assert set(groups[order][valid_mask]) == valid_groups
    assert (train_mask ^ valid_mask).all()
    assert report["counts"]["valid"] == counts(cls[order][valid_mask]).tolist()


def test_split_clean_synthetic_pool():
    cls, groups = synthetic_pool()
    train_mask, valid_mask, report = split_clean(groups, cls, 0.2, split_seed=0)
    assert (train_mask ^ valid_mask).all()
    assert not set(groups[train_mask]) & set(groups[valid_mask])  # no frame on both sides
    pool, valid = counts(cls), counts(cls[valid_mask])
    train = counts(cls[train_mask])
    for side, frac in ((valid, 0.2), (train, 0.8)):
        assert (np.abs(side - frac * pool) <= np.maximum(2, 0.05 * pool)).all()
    # class proportions of each side within 5 percentage points of the pool's
    for side in (train, valid):
        assert np.abs(side / side.sum() - pool / pool.sum()).max() < 0.05
    assert report["counts"] == {"pool": pool.tolist(), "train": train.tolist(),
                                "valid": valid.tolist()}
    again = split_clean(groups, cls, 0.2, split_seed=0)[1]
    other = split_clean(groups, cls, 0.2, split_seed=1)[1]
    assert np.array_equal(again, valid_mask) and not np.array_equal(other, valid_mask)


# ----------------------------------------------------------------------------------------------
# balance_pool: random downsampling, oversampling, none


@pytest.mark.parametrize("majority_size", [7000, 20_000])
def test_rnd_clean(majority_size):
    cls, groups = synthetic_pool()
    out = balance_pool(cls, groups, strategy="rnd", majority_size=majority_size, seed=4,
                       split_seed=0, **CLEAN)
    train_mask, valid_mask, _ = split_clean(groups, cls, 0.2, split_seed=0)
    train_cars = (cls[out.train] == CAR).sum()
    valid_cars = (cls[out.valid] == CAR).sum()
    # 80 % / 20 % of majority_size, or all the cars of that side when there are fewer
    assert train_cars == min(round(0.8 * majority_size), (train_mask & (cls == CAR)).sum())
    assert valid_cars == min(round(0.2 * majority_size), (valid_mask & (cls == CAR)).sum())
    # every minority object of the train split exactly twice, valid originals once
    rows, times = np.unique(out.train[cls[out.train] != CAR], return_counts=True)
    assert set(rows) == set(np.flatnonzero(train_mask & (cls != CAR))) and (times == 2).all()
    assert sorted(out.valid[cls[out.valid] != CAR]) == list(
        np.flatnonzero(valid_mask & (cls != CAR)))
    assert not out.valid_is_copy.any()
    assert out.train_is_copy.sum() == (train_mask & (cls != CAR)).sum()
    # no object id, copy or frame on both sides
    assert not set(out.train) & set(out.valid)
    assert not set(groups[out.train]) & set(groups[out.valid])
    # [clean] weights: the train split after downsampling, before oversampling
    expected = counts(cls[train_mask & (cls != CAR)])
    expected[CAR] = train_cars
    assert out.weight_counts.tolist() == expected.tolist()


def test_rnd_authors():
    cls, groups = synthetic_pool()
    out = balance_pool(cls, None, strategy="rnd", majority_size=7000, seed=4, **AUTHORS)
    together = counts(np.concatenate([cls[out.train], cls[out.valid]]))
    pool = counts(cls)
    # 7000 cars before the split; each minority class at twice its pool count
    expected = 2 * pool
    expected[CAR] = 7000
    assert together.tolist() == expected.tolist()
    # StratifiedKFold fold 0: a fifth of every class in valid (rounded as it deals them);
    # the cars come first in the list, so exactly 1400 of the 7000
    assert (np.abs(counts(cls[out.valid]) - together / 5) <= 1).all()
    assert (cls[out.valid] == CAR).sum() == 1400 and (cls[out.train] == CAR).sum() == 5600
    # the authors' defect: oversampled draws of an object on both sides
    assert out.report["objects_in_train_and_valid"] == len(np.intersect1d(out.train, out.valid))
    assert out.report["objects_in_train_and_valid"] > 0
    # [authors] weights: the pool before random downsampling
    assert out.weight_counts.tolist() == pool.tolist()
    # seeded: the same seed repeats, another redraws
    again = balance_pool(cls, None, strategy="rnd", majority_size=7000, seed=4, **AUTHORS)
    other = balance_pool(cls, None, strategy="rnd", majority_size=7000, seed=5, **AUTHORS)
    assert np.array_equal(again.train, out.train) and np.array_equal(again.valid, out.valid)
    assert not np.array_equal(other.train, out.train)


def test_oversampling_switches():
    cls = np.array([2, 2, 0, 1, 1, 2, 0, 1, 2, 2])
    rng = np.random.default_rng(0)
    rows, is_copy = balancing.oversample_minority(np.arange(10), cls, 3, "copy", rng)
    # person rows 2, 6; bicycle rows 3, 4, 7: originals, then each twice more
    assert rows.tolist() == [2, 6, 2, 6, 2, 6, 3, 4, 7, 3, 4, 7, 3, 4, 7]
    assert is_copy.tolist() == [False] * 2 + [True] * 4 + [False] * 3 + [True] * 6
    rows, is_copy = balancing.oversample_minority(np.arange(10), cls, 2, "random", rng)
    assert rows[:2].tolist() == [2, 6] and set(rows[2:4]) <= {2, 6}
    assert rows[4:7].tolist() == [3, 4, 7] and set(rows[7:]) <= {3, 4, 7} and len(rows) == 10


@pytest.mark.parametrize("protocol", [CLEAN, AUTHORS])
def test_none_keeps_everything(protocol):
    cls, groups = synthetic_pool(300)
    out = balance_pool(cls, groups, strategy="none", **protocol)
    assert sorted(np.concatenate([out.train, out.valid])) == list(range(len(cls)))
    assert not out.train_is_copy.any() and not out.valid_is_copy.any()
    if protocol is AUTHORS:
        assert out.weight_counts.tolist() == counts(cls).tolist()
    else:
        assert out.weight_counts.tolist() == counts(cls[out.train]).tolist()


@pytest.mark.parametrize("kwargs, key", [
    (dict(strategy="smote"), "sampling.strategy"),
    (dict(split="kfold"), "protocol.split"),
    (dict(oversample="smote"), "protocol.oversample"),
    (dict(weight_counts="valid"), "protocol.weight_counts"),
    (dict(majority_size=-1), "sampling.majority_size"),
    (dict(oversample_factor=0), "sampling.oversample_factor"),
    (dict(oversample_factor=1.5), "sampling.oversample_factor"),
    (dict(valid_fraction=0.3, split="authors"), "sampling.valid_fraction"),
    (dict(strategy="nm1"), "sampling.strategy=nm1 needs a near-miss scorer"),
    (dict(strategy="nm2", near_miss=lambda c, m, v: np.zeros(len(c)), cls=[2, 2, 2, 2],
          groups=["a", "a", "b", "b"]), "sampling.strategy=nm2 needs minority objects"),
    (dict(groups=None), "protocol.split=clean needs the group"),
    (dict(train_objects=2, **AUTHORS), "sampling.train_objects needs protocol.split=clean"),
    (dict(train_objects=7), "sampling.train_objects: 7 is more than the train split's"),
])
def test_impossible_settings(kwargs, key):
    settings = dict(cls=[2, 2, 0, 1, 2, 0], groups=["a", "a", "b", "b", "c", "c"],
                    strategy="rnd", **CLEAN)
    settings.update(kwargs)
    with pytest.raises(ValueError, match=key) as err:
        balance_pool(settings.pop("cls"), settings.pop("groups"), **settings)
    assert "\n" not in str(err.value)


def test_train_subset_takes_whole_groups_in_one_order_for_every_size():
    # train side: groups a (3 objects), b (1), c (2), d (4); e is valid. Seed 0 permutes the
    # 4 sorted names as rng.permutation(4) — the order is read from numpy, the prefix rule
    # is checked by hand: keep groups while the running total stays <= size
    groups = np.array(list("aaabccddddee"))
    train = groups != "e"
    order = np.array(list("abcd"))[np.random.default_rng(0).permutation(4)]
    sizes = {"a": 3, "b": 1, "c": 2, "d": 4}
    totals = np.cumsum([sizes[g] for g in order])
    kept_before = set()
    for size in range(1, 11):
        kept = balancing.train_subset(groups, train, size, split_seed=0)
        n_groups = max(1, int((totals <= size).sum()))
        assert set(groups[kept]) == set(order[:n_groups]), size
        assert not kept[~train].any()  # the valid side is never touched
        assert kept_before <= set(groups[kept])  # nested: a larger set holds the smaller
        kept_before = set(groups[kept])
    assert kept_before == set("abcd")


def test_train_objects_shrinks_train_and_keeps_valid():
    cls, groups = synthetic_pool(600)
    full = balance_pool(cls, groups, strategy="none", split_seed=3, **CLEAN)
    part = balance_pool(cls, groups, strategy="none", split_seed=3, train_objects=500, **CLEAN)
    assert sorted(part.valid) == sorted(full.valid)
    assert set(part.train) < set(full.train)
    assert 500 - 11 < len(part.train) <= 500  # whole frames of at most 11 objects
    assert part.report["split"]["train_objects"] == len(part.train)
    assert part.weight_counts.tolist() == counts(cls[part.train]).tolist()
    # under rnd the subset's cars are downsampled as usual (here fewer than the target: all)
    rnd = balance_pool(cls, groups, strategy="rnd", majority_size=7000, split_seed=3,
                       train_objects=500, **CLEAN)
    assert set(rnd.train[~rnd.train_is_copy]) == set(part.train)


# ----------------------------------------------------------------------------------------------
# Near-miss


def plain_md2(x: torch.Tensor, y: torch.Tensor) -> float:
    """Monodepth2's SSIM dissimilarity of one pair, written out with pooling."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    x, y = (F.pad(t[None], (1, 1, 1, 1), mode="reflect") for t in (x, y))
    mx, my = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sx = F.avg_pool2d(x * x, 3, 1) - mx ** 2
    sy = F.avg_pool2d(y * y, 3, 1) - my ** 2
    sxy = F.avg_pool2d(x * y, 3, 1) - mx * my
    ssim = (2 * mx * my + c1) * (2 * sxy + c2) / ((mx ** 2 + my ** 2 + c1) * (sx + sy + c2))
    return float(torch.clamp((1 - ssim) / 2, 0, 1).mean())


def brute_force_keep(crops, cars, minority, variant, flavour, kn, size) -> list[int]:
    """The near-miss keep rule, one pair at a time: [clean] Wang SSIM, NM1 averages the KN
    most similar, NM2 the KN least similar; [authors] Monodepth2 dissimilarity, NM1 the KN
    smallest, NM2 the KN largest; keep the `size` cars with the highest average."""
    unit = torch.as_tensor(crops).float() / 255
    kn = min(kn, len(minority))
    means = []
    for car in cars:
        if flavour == "clean":
            values = [float(ssim_wang(unit[car][None], unit[m][None])) for m in minority]
            nearest_first = sorted(values, reverse=True)
        else:
            values = [plain_md2(unit[car], unit[m]) for m in minority]
            nearest_first = sorted(values)
        chosen = nearest_first[:kn] if variant == "nm1" else nearest_first[-kn:]
        means.append(sum(chosen) / kn)
    ranked = sorted(range(len(cars)), key=lambda i: -means[i])
    return sorted(int(cars[i]) for i in ranked[:size])


def near_miss_pool(n_cars=14, n_minority=13, seed=0):
    """Crops with structure (blurred blobs of varying scale) so that SSIM values differ."""
    g = torch.Generator().manual_seed(seed)
    n = n_cars + n_minority
    noise = torch.rand(n, 3, 8, 8, generator=g)
    crops = F.interpolate(noise, size=(58, 58), mode="bilinear", align_corners=False)
    crops = (0.7 * crops + 0.3 * torch.rand(n, 3, 58, 58, generator=g)) * 255
    cls = np.array([CAR] * n_cars + [0, 1, 3, 4, 5, 6] * 3)[:n]
    order = np.random.default_rng(seed).permutation(n)  # cars and minority interleaved
    return crops.to(torch.uint8).numpy()[order], cls[order]


@pytest.mark.parametrize("flavour", ["clean", "authors"])
@pytest.mark.parametrize("variant", ["nm1", "nm2"])
def test_near_miss_authors_flow_equals_brute_force(flavour, variant):
    crops, cls = near_miss_pool()
    scorer = NearMissScorer(crops, flavour, progress=False, car_chunk=3, minority_chunk=5)
    out = balance_pool(cls, None, strategy=variant, majority_size=6, seed=0, split="authors",
                       oversample="random", weight_counts="authors", near_miss=scorer)
    cars, minority = np.flatnonzero(cls == CAR), np.flatnonzero(cls != CAR)
    kept = sorted(set(out.train[cls[out.train] == CAR]) | set(out.valid[cls[out.valid] == CAR]))
    # KN = 10 of the 13 minority crops: NM1 and NM2 see different neighbours
    assert kept == brute_force_keep(crops, cars, minority, variant, flavour, 10, 6)
    # [authors] weights after near-miss downsampling, before oversampling
    expected = counts(cls[minority])
    expected[CAR] = 6
    assert out.weight_counts.tolist() == expected.tolist()


@pytest.mark.parametrize("flavour", ["clean", "authors"])
@pytest.mark.parametrize("variant", ["nm1", "nm2"])
def test_near_miss_clean_flow_equals_brute_force(flavour, variant):
    crops, cls = near_miss_pool(n_cars=16, n_minority=12, seed=1)
    groups = np.arange(len(cls)) // 2  # frames of two objects
    scorer = NearMissScorer(crops, flavour, progress=False)
    out = balance_pool(cls, groups, strategy=variant, majority_size=10, split_seed=2,
                       split="clean", oversample="copy", weight_counts="clean",
                       near_miss=scorer)
    train_mask, valid_mask, _ = split_clean(groups, cls, 0.2, split_seed=2)
    # the minority set: unique train-split crops; KN = min(10, their count)
    minority = np.flatnonzero(train_mask & (cls != CAR))
    for side_mask, rows, size in ((train_mask, out.train, 8), (valid_mask, out.valid, 2)):
        side_cars = np.flatnonzero(side_mask & (cls == CAR))
        expected = brute_force_keep(crops, side_cars, minority, variant, flavour, 10,
                                    min(size, len(side_cars)))
        assert sorted(rows[cls[rows] == CAR]) == expected


def test_near_miss_kn_is_capped_by_the_minority_count():
    crops, cls = near_miss_pool(n_cars=5, n_minority=4)
    cars, minority = np.flatnonzero(cls == CAR), np.flatnonzero(cls != CAR)
    # with 4 minority crops, KN = 4: NM1 and NM2 average the same four values
    scorer = NearMissScorer(crops, "clean", progress=False)
    nm1, nm2 = scorer(cars, minority, "nm1"), scorer(cars, minority, "nm2")
    np.testing.assert_allclose(nm1, nm2, rtol=1e-6)
    unit = torch.as_tensor(crops).float() / 255
    by_hand = [np.mean([float(ssim_wang(unit[c][None], unit[m][None])) for m in minority])
               for c in cars]
    np.testing.assert_allclose(nm1, by_hand, atol=1e-6)


def test_near_miss_ties_keep_pool_order():
    # equal scores: the earlier car wins (stable sort), so the result never depends on chance
    cls = np.array([2, 0, 2, 2, 2, 0, 0, 0, 0])
    out = balance_pool(cls, None, strategy="nm1", majority_size=3, near_miss=lambda c, m, v:
                       np.array([0.5, 0.7, 0.5, 0.7]), **AUTHORS)
    # cars are rows 0, 2, 3, 4 with scores 0.5, 0.7, 0.5, 0.7: rows 2 and 4, then of the
    # tied rows 0 and 3 the first
    kept = np.concatenate([out.train, out.valid])
    assert sorted(kept[cls[kept] == CAR]) == [0, 2, 4]


def test_near_miss_cache(tmp_path, monkeypatch):
    crops, cls = near_miss_pool()
    cars, minority = np.flatnonzero(cls == CAR), np.flatnonzero(cls != CAR)
    scorer = NearMissScorer(crops, "clean", cache_dir=tmp_path, progress=False)
    first = scorer(cars, minority, "nm1")
    files = list(tmp_path.glob("near_miss_*.npy"))
    assert len(files) == 1
    # a second job with the same inputs reads the file and computes nothing
    def no_compute(*args, **kwargs):
        raise AssertionError("recomputed despite the cache")
    monkeypatch.setattr(near_miss, "near_miss_table", no_compute)
    cached = NearMissScorer(crops, "clean", cache_dir=tmp_path, progress=False)
    np.testing.assert_array_equal(cached(cars, minority, "nm1"), first)
    assert cached(cars, minority, "nm2").shape == first.shape  # both variants in one table
    # anything the scores depend on changes the key
    monkeypatch.undo()
    NearMissScorer(crops, "clean", kn=3, cache_dir=tmp_path, progress=False)(cars, minority,
                                                                            "nm1")
    NearMissScorer(crops, "authors", cache_dir=tmp_path, progress=False)(cars, minority, "nm1")
    NearMissScorer(crops, "clean", cache_dir=tmp_path, progress=False)(cars, minority[:-1],
                                                                     "nm1")
    assert len(list(tmp_path.glob("near_miss_*.npy"))) == 4
