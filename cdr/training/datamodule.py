"""The LightningDataModule: object table and crop cache -> training, validation and test
batches with the paper's balancing and augmentation (docs/method.md §9–§11), under either protocol.

Crops stay in memory as uint8, so an epoch decodes no image. They are read at their first
use (the fast path's batches carry features instead and never read them), and a sweep's later
jobs reuse those this process read while the crop cache is unchanged. Every random draw comes
from a generator seeded by (seed, epoch) (the order of an epoch) or (seed, epoch, batch) (the
augmentation of a batch, the feature view a sample gets), so a run resumed from the end of an
epoch draws exactly what an uninterrupted run draws."""

from __future__ import annotations

import logging
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from cdr.classes import CLASS_NAMES, MAJORITY_CLASS
from cdr.data.memo import FileMemo
from cdr.data.prepare import Prepared
from cdr.device import resolve_device
from cdr.errors import ConfigError
from cdr.io import atomic_write_json, stable_hash
from cdr.method.augment import augment_batch, augment_generator, augmentation_eligible
from cdr.method.balancing import BalancedSplit, SamplingSpec, balance_pool
from cdr.method.losses import effective_number_weights
from cdr.method.near_miss import NEAR_MISS_STRATEGIES, NearMissScorer
from cdr.method.prior import fit_heights
from cdr.method.protocol import ProtocolSpec
from cdr.seeds import derived_seed
from cdr.training.batch import Batch, make_batch, meta_from_table
from cdr.training.features import FeatureStore

log = logging.getLogger(__name__)

#: a data set without test split lists (every frame pool: kitti_object or kitti_raw without
#: data.splits) is tested on this fraction of its frames (raw layout: of its drives, whose
#: neighbouring frames are near copies), held out of training
HELD_OUT_FRACTION = 0.2
#: the crops read in this process, in table order (a KITTI-sized set's are some 370 MB)
_CROPS = FileMemo(max_entries=1)


def held_out_keys(keys, fraction: float = HELD_OUT_FRACTION) -> list[str]:
    """The test frames (or drives) of a data set without test split lists: `fraction` of
    them (at least one, never all) with the lowest hash of their key. They depend on the data
    alone, not on a run's seeds, so every training run and eval.py hold out the same ones."""
    keys = sorted(set(keys))
    n = min(max(1, round(fraction * len(keys))), len(keys) - 1)
    return sorted(sorted(keys, key=stable_hash)[:max(n, 0)])


class EpochOrder(Sampler[int]):
    """The order of one epoch: a permutation drawn from (seed, epoch), or the identity.
    Lightning calls `set_epoch` at the start of every epoch."""

    def __init__(self, n: int, shuffle: bool, seed: int):
        self.n, self.shuffle, self.seed, self.epoch = n, shuffle, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        if not self.shuffle:
            return iter(range(self.n))
        g = torch.Generator().manual_seed(derived_seed(self.seed, self.epoch))
        return iter(torch.randperm(self.n, generator=g).tolist())


class IndexBatch(list):
    """Positions of one batch, with the epoch and batch index that seed its draws. Under
    data parallelism the positions are this process's `share` of a global batch of
    `drawn_for` positions: draws are made for the global batch and the share's kept."""

    def __init__(self, positions, epoch: int, batch: int, drawn_for: int | None = None,
                 share: slice = slice(None)):
        super().__init__(positions)
        self.epoch, self.batch = epoch, batch
        self.drawn_for = len(self) if drawn_for is None else drawn_for
        self.share = share


class EpochBatches(Sampler[IndexBatch]):
    """Batches of an EpochOrder. Under data parallelism (world_size > 1) every process
    draws the same global batches and takes its own share of each, so the union of the
    processes' batches is the single-process batch. `batch_size` is the global batch: each
    process gets batch_size / world_size of it (one more for the first processes when it does
    not divide)."""

    def __init__(self, order: EpochOrder, batch_size: int, rank: int = 0, world_size: int = 1):
        self.sampler, self.batch_size = order, batch_size
        self.rank, self.world_size = rank, world_size

    def __len__(self) -> int:
        return -(-self.sampler.n // self.batch_size)

    def __iter__(self):
        positions = list(self.sampler)
        share = slice(self.rank, None, self.world_size)
        for b, start in enumerate(range(0, len(positions), self.batch_size)):
            chunk = positions[start:start + self.batch_size]
            yield IndexBatch(chunk[share], self.sampler.epoch, b, len(chunk), share)


def _identity(batch: Batch) -> Batch:
    return batch


class RowsDataset(Dataset):
    """Rows of a split (with repeats for oversampled copies) as whole batches: `__getitems__`
    gathers a batch with one tensor index, no per-item collate."""

    def __init__(self, meta: dict[str, torch.Tensor], rows: np.ndarray, *,
                 crops: torch.Tensor | None = None, features: torch.Tensor | None = None,
                 views: torch.Tensor | None = None, augment: np.ndarray | None = None,
                 seed: int = 0):
        self.meta, self.rows = meta, torch.as_tensor(rows, dtype=torch.long)
        self.crops, self.features, self.views = crops, features, views
        self.augment = None if augment is None else torch.as_tensor(augment, dtype=torch.bool)
        self.seed = seed

    def __len__(self) -> int:
        return len(self.rows)

    def __getitems__(self, positions: IndexBatch) -> Batch:
        pos = torch.as_tensor(list(positions), dtype=torch.long)
        rows = self.rows[pos]
        epoch, batch = getattr(positions, "epoch", 0), getattr(positions, "batch", 0)
        drawn_for = getattr(positions, "drawn_for", len(rows))
        share = getattr(positions, "share", slice(None))
        inputs = {}
        if self.crops is not None:
            inputs["crops"] = self.crops[rows]
        elif self.features is None:  # a head that takes the box inputs alone
            pass
        elif self.views is None:
            inputs["features"] = self.features[rows]
        else:  # fast path: one of each row's stored views, drawn per (seed, epoch, batch)
            g = torch.Generator().manual_seed(derived_seed(self.seed, epoch, batch, 1))
            n_views = self.views[rows]
            choice = (torch.rand(drawn_for, generator=g)[share] * n_views).long()
            inputs["features"] = self.features[rows, choice]
        return make_batch(self.meta, rows, **inputs,
                          augment=None if self.augment is None else self.augment[pos],
                          epoch=epoch, batch_index=batch, drawn_for=drawn_for,
                          share_start=share.start or 0, share_step=share.step or 1)

    def __getitem__(self, position: int) -> Batch:
        return self.__getitems__(IndexBatch([position], 0, 0))


class CDRDataModule(L.LightningDataModule):
    """Balanced train/valid splits of the pool and the test set of a prepared data set.

    `setup()` balances once (idempotent) and sets `class_weights` (β, the fifth axis), so
    `run(cfg)` can build the model with them before fitting. With `features` (a FeatureStore,
    the fast path) batches carry backbone features instead of crops. Rows are the object
    table's rows throughout."""

    def __init__(self, prepared: Prepared, protocol: ProtocolSpec, sampling: SamplingSpec, *,
                 batch_size: int = 512, eval_batch_size: int | None = None,
                 num_workers: int = 0, pin_memory: bool = False, seed: int = 0,
                 split_seed: int = 0, augment: bool = True, beta: float = 0.99,
                 near_miss_device: str = "auto", features: FeatureStore | None = None,
                 output_dir: str | Path | None = None, test_splits: tuple[str, ...] = ("test",),
                 balance: bool = True, with_crops: bool = True):
        super().__init__()
        if batch_size < 1:
            raise ValueError(f"datamodule.batch_size: must be >= 1, got {batch_size}")
        if num_workers < 0:
            raise ValueError(f"datamodule.num_workers: must be >= 0, got {num_workers}")
        self.prepared, self.protocol, self.sampling = prepared, protocol, sampling
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers, self.pin_memory = num_workers, pin_memory
        self.seed, self.split_seed, self.augment, self.beta = seed, split_seed, augment, beta
        self.near_miss_device = near_miss_device
        self.features = features
        self.output_dir = Path(output_dir) if output_dir else None
        self.test_splits, self.balance = tuple(test_splits), balance
        #: False for a head that takes the box inputs alone (model.image_features=false):
        #: batches carry no crops, nothing is augmented, and the crops are loaded only when
        #: near-miss balancing scores them
        self.with_crops = with_crops
        self._crops: torch.Tensor | None = None
        self.table = None
        #: where the test objects come from: {"source": "split lists"}, or the held-out frames
        self.test_set: dict | None = None
        self.balanced: BalancedSplit | None = None
        self.class_weights: np.ndarray | None = None

    @classmethod
    def for_evaluation(cls, prepared: Prepared, splits: tuple[str, ...] = ("test",),
                       batch_size: int = 512, with_crops: bool = True) -> CDRDataModule:
        """Only a test loader over the objects of `splits` ("pool", "test"): no balancing,
        no augmentation (eval.py)."""
        return cls(prepared, ProtocolSpec(), SamplingSpec(strategy="none"),
                   batch_size=batch_size, augment=False, test_splits=splits, balance=False,
                   with_crops=with_crops)

    # --- setup ------------------------------------------------------------------------------

    def setup(self, stage: str | None = None) -> None:
        if self.table is None:
            self._load()
        if self.balance and self.balanced is None:
            self._balance()

    def _load(self) -> None:
        table = self.table = self.prepared.load_table()
        self.meta = meta_from_table(table)
        source = table["source_split"]
        self.test_set = {"source": "split lists"}
        test_lists = (self.prepared.summary.get("data") or {}).get("test_lists")
        if len(table) and not test_lists and not (source == "test").any():
            raw = (table["drive"] != "").any()
            unit, keys = ("drive", table["drive"]) if raw else ("frame", table["frame_key"])
            held = held_out_keys(keys)
            source = np.where(np.isin(keys, held), "test", source)
            self.test_set = {"source": f"held-out {unit}s", "fraction": HELD_OUT_FRACTION,
                             "rule": f"lowest hash of the {unit} key", "held_out": held}
            log.warning("no test split lists: testing on %d of %d %ss held out of training "
                        "(%s; data.splits.test sets a test set)", len(held), len(set(keys)),
                        unit, ", ".join(held))
        self.pool_index = np.flatnonzero(source == "pool")
        self.test_rows = np.flatnonzero(np.isin(source, self.test_splits))

    @property
    def crops(self) -> torch.Tensor | None:
        """Every crop of the table as one uint8 tensor in table order, read at first use;
        None for a head that takes the box inputs alone (unless near-miss balancing scores
        the crops). Batches only gather rows of it: it is never changed in place."""
        near_miss = self.balance and self.sampling.strategy in NEAR_MISS_STRATEGIES
        if self._crops is None and (self.with_crops or near_miss):
            paths = [self.prepared.table_path] + [self.prepared.crops_path(split)
                                                  for split in ("pool", "test")]
            self._crops = _CROPS.get(str(self.prepared.crops_dir), paths, self._read_crops)
        return self._crops

    def _read_crops(self) -> torch.Tensor:
        # the cache stores one array per split
        source = self.table["source_split"]
        pool, test = (self.prepared.load_crops(split) for split in ("pool", "test"))
        crops = np.empty((len(self.table), *pool.shape[1:]), dtype=np.uint8)
        crops[source == "pool"] = pool
        crops[source == "test"] = test
        return torch.from_numpy(crops)

    def _balance(self) -> None:
        pool_cls = self.table["cls"][self.pool_index]
        self._check_data(pool_cls)
        # [clean] split groups: the drive (raw layout) or the frame (object split)
        drive, frame = self.table["drive"][self.pool_index], self.table["frame_key"][
            self.pool_index]
        groups = np.where(drive != "", drive, frame)
        scorer = None
        if self.sampling.strategy in NEAR_MISS_STRATEGIES:
            scorer = NearMissScorer(self.crops[self.pool_index].numpy(), self.protocol.near_miss,
                                    kn=self.sampling.kn,
                                    cache_dir=self.prepared.crops_dir / "near_miss",
                                    device=resolve_device(self.near_miss_device))
        self.balanced = balance_pool(
            pool_cls, groups, strategy=self.sampling.strategy, split=self.protocol.split,
            oversample=self.protocol.oversample, weight_counts=self.protocol.weight_counts,
            majority_size=self.sampling.majority_size,
            oversample_factor=self.sampling.oversample_factor,
            valid_fraction=self.sampling.valid_fraction, seed=self.seed,
            split_seed=self.split_seed, near_miss=scorer,
            train_objects=self.sampling.train_objects)
        self.train_rows = self.pool_index[self.balanced.train]
        self.valid_rows = self.pool_index[self.balanced.valid]
        self.class_weights = effective_number_weights(self.balanced.weight_counts, self.beta)
        log.info("class weights (beta %s): %s", self.beta, ", ".join(
            f"{n} {w:.4f}" for n, w in zip(CLASS_NAMES, self.class_weights) if w))
        if self.output_dir is not None:
            self.save_assignment(self.output_dir / "split.json")

    def _check_data(self, pool_cls: np.ndarray) -> None:
        s = self.sampling
        if len(pool_cls) == 0:
            raise ConfigError(f"data: {self.prepared.table_path} has no pool objects to train on")
        if s.strategy != "none" and s.majority_size > len(pool_cls):
            raise ConfigError(f"sampling.majority_size: {s.majority_size} is larger than the "
                             f"pool ({len(pool_cls)} objects)")
        if s.strategy != "none" and not (pool_cls != MAJORITY_CLASS).any():
            raise ConfigError(f"sampling.strategy: {s.strategy} needs minority-class objects; "
                             f"the pool of {self.prepared.table_path} has none")

    def save_assignment(self, path: Path) -> None:
        """The train/valid assignment of this run: object ids (train repeats copies)."""
        ids = self.meta["object_id"].numpy()
        atomic_write_json(path, {
            "train": ids[self.train_rows].tolist(),
            "train_is_copy": self.balanced.train_is_copy.tolist(),
            "valid": ids[self.valid_rows].tolist(), "test": ids[self.test_rows].tolist(),
            "class_weights": self.class_weights.tolist(), "report": self.balanced.report})

    # --- loaders ----------------------------------------------------------------------------

    def _rank(self) -> tuple[int, int]:
        trainer = getattr(self, "trainer", None)
        return (trainer.global_rank, trainer.world_size) if trainer else (0, 1)

    def _loader(self, rows: np.ndarray, batch_size: int, training: bool) -> DataLoader:
        rank, world = self._rank()
        dataset = self._dataset(rows, training)
        order = EpochOrder(len(dataset), shuffle=training, seed=self.seed)
        return DataLoader(dataset, batch_sampler=EpochBatches(order, batch_size, rank, world),
                          collate_fn=_identity, num_workers=self.num_workers,
                          pin_memory=self.pin_memory,
                          persistent_workers=self.num_workers > 0)

    def _dataset(self, rows: np.ndarray, training: bool) -> RowsDataset:
        if not self.with_crops:
            return RowsDataset(self.meta, rows, seed=self.seed)
        augment = None
        if training and self.augment and self.features is None:
            augment = augmentation_eligible(self.meta["cls"][rows], training=True).numpy()
        if self.features is None:
            return RowsDataset(self.meta, rows, crops=self.crops, augment=augment,
                               seed=self.seed)
        if training and self.features.train is not None:
            return RowsDataset(self.meta, rows, features=self.features.train,
                               views=self.features.n_views, seed=self.seed)
        return RowsDataset(self.meta, rows, features=self.features.eval, seed=self.seed)

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_rows, self.batch_size, training=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.valid_rows, self.eval_batch_size, training=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.test_rows, self.eval_batch_size, training=False)

    # --- augmentation, on the device the batch trains on -------------------------------------

    def on_after_batch_transfer(self, batch: Batch, dataloader_idx: int) -> Batch:
        if batch.augment is None or batch.crops is None or not batch.augment.any():
            return batch
        g = augment_generator(self.seed, batch.epoch, batch.batch_index, batch.crops.device)
        return batch.replace(crops=augment_batch(batch.crops, batch.augment, g,
                                                 batch.drawn_for or len(batch), batch.share))

    def camera(self) -> dict:
        """Median normalised focal lengths of the training objects' frames."""
        rows = torch.as_tensor(self.train_rows)
        size = self.meta["frame_size"][rows].float()
        return {"fx_norm": float((self.meta["fx"][rows] / size[:, 0]).median()),
                "fy_norm": float((self.meta["fy"][rows] / size[:, 1]).median())}

    def prior_heights(self) -> list[float]:
        """The pinhole prior's per-class heights, fitted on the training split's originals
        (oversampled copies left out; cdr.method.prior.fit_heights)."""
        rows = torch.as_tensor(self.train_rows[~self.balanced.train_is_copy])
        box = self.meta["box"][rows]
        return fit_heights(self.meta["distance"][rows].numpy(), (box[:, 3] - box[:, 1]).numpy(),
                           self.meta["fy"][rows].numpy(), self.meta["cls"][rows].numpy())

    def describe(self) -> dict:
        counts = self.balanced.report["counts"]
        return {"train": counts["train"], "valid": counts["valid"],
                "train_objects": int((~self.balanced.train_is_copy).sum()),
                "test": np.bincount(self.meta["cls"][self.test_rows].numpy(),
                                    minlength=len(CLASS_NAMES)).tolist(),
                "class_weights": self.class_weights.tolist(), "test_set": self.test_set}
