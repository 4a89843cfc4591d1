"""The fast path: a frozen backbone's features computed once (float16 on disk, in memory
while training), so an epoch is the regression head alone.

Views. View 0 of a sample is its un-augmented crop. With `views: K`, minority-class pool
samples get K − 1 more views drawn with the training augmentation; under
`train_mode: authors` every view of every sample (cars too) is a forward with stochastic
depth on, as the authors' frozen-but-train-mode backbone saw it. Each epoch a training sample
is served one of its views at random (cdr.training.datamodule). Validation and test always get the
deterministic eval-mode features of the un-augmented crop.

`views: 1` with `train_mode: eval` is exact for [clean] without augmentation. K > 1 is an
approximation of per-epoch augmentation (and of per-epoch stochastic depth under authors):
K fixed draws instead of a fresh one every epoch.

The store lives beside the crop cache, under a key of everything it depends on (the crop
cache, the backbone's weights hash, the input normalisation, memory format, views, train
mode, augmentation and its seed, code version, and the backbone's input size and feature taps
where they are set), built once under a file lock and reused by
every run and sweep job. Within one process (a sweep's jobs) a store unchanged since it was
last checked and loaded is neither checked nor read again (`cdr.data.memo`)."""

from __future__ import annotations

import json
import logging
import sys
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from cdr.data.memo import FileMemo, checked_whole
from cdr.data.prepare import Prepared
from cdr.device import resolve_device
from cdr.io import (
    MANIFEST,
    atomic_save_npy,
    atomic_write_json,
    cache_lock,
    npy_problem,
    stable_hash,
    verified,
    write_manifest,
)
from cdr.method.augment import augment_batch, augment_generator, augmentation_eligible
from cdr.seeds import derived_seed

log = logging.getLogger(__name__)

#: in every store's key: bumping it rebuilds the stores made by older code
FEATURE_CODE_VERSION = 2
#: the stores' tensors loaded in this process (a KITTI-sized store's are some 120 MB)
_LOADED = FileMemo(max_entries=2)
#: a store's arrays (train views and their counts only where it has them)
STORE_ARRAYS = ("eval", "train", "n_views")


@dataclass
class FeatureStore:
    """Rows are the object table's rows."""
    #: (N, C) float16 eval-mode features of the un-augmented crops
    eval: torch.Tensor
    #: (N, K, C) float16 training views, or None when training uses `eval`
    train: torch.Tensor | None
    #: (N,) number of distinct views of each row (1 for cars in eval mode, and test rows)
    n_views: torch.Tensor | None
    path: Path
    #: whether this call computed the store (False: loaded)
    built: bool = False

    def nbytes(self) -> int:
        tensors = [self.eval] + ([self.train] if self.train is not None else [])
        return sum(t.numel() * t.element_size() for t in tensors)


def store_key(prepared: Prepared, net, views: int, augment: bool, seed: int) -> str:
    backbone = net.backbone
    return stable_hash({
        # the table folder's name is the key of every input file, the crop folder's that of
        # the table's content and the crop spec: a changed input gives a new store
        "crops": f"{prepared.table_dir.name}/{prepared.crops_dir.name}",
        "weights": backbone.weights_hash,
        "normalize": net.normalize, "channels_last": net.channels_last, "views": views,
        "stochastic_depth": _stochastic_depth(net), "augment": augment, "seed": seed,
        "version": FEATURE_CODE_VERSION, **backbone.key_settings()})


def _stochastic_depth(net) -> bool:
    """Training views see stochastic depth: the authors' frozen backbone in train mode."""
    return net.backbone.train_mode == "authors"


def feature_store(prepared: Prepared, net, *, views: int = 1, augment: bool = True,
                  seed: int = 0, device: str = "auto", batch_size: int = 256,
                  progress: bool = True) -> FeatureStore:
    """Load the store of this key, or build it with `net`'s backbone (frozen)."""
    if not net.backbone.freeze:
        raise ValueError("fast_path: needs a frozen backbone (backbone.freeze=true); a trained "
                         "backbone's features change every step")
    if views < 1:
        raise ValueError(f"aug_views: must be >= 1, got {views}")
    path = prepared.crops_dir / f"features-{store_key(prepared, net, views, augment, seed)}"
    path.mkdir(parents=True, exist_ok=True)
    with cache_lock(path / ".lock", "the fast path's feature store"):
        built = _damaged(path) is not None
        if built:
            _build(prepared, net, path, views, augment, seed, resolve_device(device), batch_size,
                   progress)
        store = _load(path)
    store.built = built
    return store


def _store_files(path: Path) -> tuple[str, ...]:
    """The files of a whole store (train views only where done.json says it has them)."""
    done = json.loads((path / "done.json").read_text(encoding="utf-8"))
    views = ("train.npy", "n_views.npy") if done.get("with_train_views") else ()
    return ("eval.npy", *views, "done.json")


def _damaged(path: Path) -> str | None:
    """None when the store is whole (its manifest matches; a store written before manifests
    existed is checked by structure, `verified`). Else why it is built (again): a damaged
    store is said in one line and cleared; an unfinished one keeps its finished parts."""
    if not (path / "done.json").is_file() and not (path / MANIFEST).is_file():
        return "not built yet"
    try:
        names = _store_files(path)
        problem = checked_whole(path, names, MANIFEST, partial(verified, path, names))
    except (OSError, ValueError):
        problem = "done.json is missing or unreadable"
    if problem:
        log.warning("%s: %s; the feature store is built again", path, problem)
        for part in path.iterdir():
            if part.name != ".lock":
                part.unlink()
    return problem


def _load(path: Path) -> FeatureStore:
    """The store's tensors, read once in this process while its files are unchanged (they
    are only ever indexed, never changed in place)."""
    tensors = _LOADED.get(str(path), [path / f"{name}.npy" for name in STORE_ARRAYS],
                          partial(_read_arrays, path))
    return FeatureStore(**dict(zip(STORE_ARRAYS, tensors)), path=path)


def _read_arrays(path: Path) -> tuple[torch.Tensor | None, ...]:
    return tuple(torch.from_numpy(np.load(path / f"{name}.npy"))
                 if (path / f"{name}.npy").exists() else None for name in STORE_ARRAYS)


@torch.no_grad()
def _all_crops(prepared: Prepared, table) -> torch.Tensor:
    """Every crop of the table (pool and test), uint8, in table order."""
    crops = torch.empty((len(table), 3, prepared.crop_spec.side, prepared.crop_spec.side),
                        dtype=torch.uint8)
    for split in ("pool", "test"):
        crops[torch.as_tensor(table["source_split"] == split)] = torch.from_numpy(
            prepared.load_crops(split))
    return crops


def _views_per_row(in_pool: torch.Tensor, minority: torch.Tensor, views: int, stochastic: bool,
                   augment: bool) -> torch.Tensor:
    """Stored views of each row: training views exist for pool rows only (every pool row
    under stochastic depth, the minority rows under augmentation); test rows keep one (never
    served in training)."""
    n_views = torch.ones(len(in_pool), dtype=torch.int64)
    if stochastic:
        n_views[in_pool] = views
    elif augment:
        n_views[in_pool & minority] = views
    return n_views


def _build(prepared: Prepared, net, path: Path, views: int, augment: bool, seed: int,
           device: torch.device, batch_size: int, progress: bool) -> None:
    table = prepared.load_table()
    in_pool = torch.as_tensor(table["source_split"] == "pool")
    crops = _all_crops(prepared, table)
    stochastic = _stochastic_depth(net)
    minority = augmentation_eligible(torch.as_tensor(table["cls"]), training=True)
    n_views = _views_per_row(in_pool, minority, views, stochastic, augment)
    with_train = bool((n_views > 1).any()) or stochastic
    backbone = net.backbone
    original_device = next(backbone.parameters()).device
    backbone.to(device)
    bar = tqdm(total=len(table) + (int(n_views[in_pool].sum()) if with_train else 0),
               desc="feature store", unit="crop", disable=not progress, file=sys.stderr)
    log.info("building the feature store %s (%d views, stochastic depth %s)", path, views,
             stochastic)

    def embed(batch: torch.Tensor, train_mode: bool) -> torch.Tensor:
        backbone.train(train_mode)
        out = net.embed(batch.to(device)).to(torch.float16).cpu()
        bar.update(len(batch))
        return out

    # an interrupted build keeps its finished parts (eval features, then one file per view)
    # and the next build picks up after the last of them
    eval_path = path / "eval.npy"
    if eval_path.exists() and not npy_problem(eval_path):
        features = torch.from_numpy(np.load(eval_path))
        bar.update(len(features))
    else:
        features = torch.cat([embed(crops[i:i + batch_size], False)
                              for i in range(0, len(crops), batch_size)])
        atomic_save_npy(eval_path, features.numpy())
    if with_train:
        train = features[:, None].repeat(1, views, 1)
        for view in range(views):
            if view == 0 and not stochastic:
                continue  # the eval features are view 0
            rows = torch.nonzero(in_pool & (n_views > view)).squeeze(1)
            if len(rows) == 0:
                continue
            part = path / f"view-{view}.npy"
            if part.exists() and not npy_problem(part):
                train[rows, view] = torch.from_numpy(np.load(part))
                bar.update(len(rows))
                continue
            view_features = _embed_view(embed, crops, rows, minority, view, seed, augment,
                                        stochastic, device, batch_size)
            train[rows, view] = view_features
            atomic_save_npy(part, view_features.numpy())
        atomic_save_npy(path / "train.npy", train.numpy())
        atomic_save_npy(path / "n_views.npy", n_views.numpy())
    bar.close()
    backbone.to(original_device)
    backbone.train(False)
    atomic_write_json(path / "done.json", {
        "views": views, "stochastic_depth": stochastic, "augment": augment, "seed": seed,
        "weights_hash": backbone.weights_hash, "normalize": net.normalize,
        **backbone.key_settings(),
        "crops": prepared.crops_dir.name, "rows": len(table),
        "with_train_views": with_train})
    write_manifest(path, _store_files(path))
    for part in path.glob("view-*.npy"):
        part.unlink()


def _embed_view(embed, crops: torch.Tensor, rows: torch.Tensor, minority: torch.Tensor,
                view: int, seed: int, augment: bool, stochastic: bool, device: torch.device,
                batch_size: int) -> torch.Tensor:
    """Features of view `view` of `rows`: augmented (minority rows, views > 0) and/or with
    stochastic depth. Stochastic depth draws from torch's global generator: it is seeded per
    view (so a resumed build equals an uninterrupted one) and the caller's state given back."""
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(derived_seed(seed, view, bits=64))
        out = []
        for b, i in enumerate(range(0, len(rows), batch_size)):
            r = rows[i:i + batch_size]
            batch = crops[r].to(device)
            if view > 0 and augment:
                g = augment_generator(seed, view, b, device)
                batch = augment_batch(batch, minority[r].to(device), g)
            out.append(embed(batch, stochastic))
    return torch.cat(out)
