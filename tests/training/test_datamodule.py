"""The DataModule on the synthetic_tiny data set: batches, seeds, augmentation only where it
belongs, class weights, the saved assignment, and the config checks."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import compose

import cdr.data.memo
from cdr.classes import MAJORITY_CLASS
from cdr.errors import ConfigError
from cdr.experiment.specs import RunSpec, crop_spec, protocol_spec, sampling_spec
from cdr.method.balancing import SamplingSpec
from cdr.method.losses import effective_number_weights
from cdr.method.protocol import ProtocolSpec
from cdr.training.datamodule import CDRDataModule

AUTHORS = ProtocolSpec()
CLEAN = ProtocolSpec("clean", "clean", "frame", True, "eval", "clean", "copy", "clean", "clean",
                     "exact", "calib")


def datamodule(prepared, protocol=AUTHORS, tmp_path=None, **kw) -> CDRDataModule:
    args = {"batch_size": 8, "seed": 0, **kw}
    sampling = args.pop("sampling", SamplingSpec(majority_size=20))
    dm = CDRDataModule(prepared, protocol, sampling, output_dir=tmp_path, **args)
    dm.setup("fit")
    return dm


def epoch_batches(loader, epoch):
    loader.batch_sampler.sampler.set_epoch(epoch)
    return list(loader)


def test_batches_and_their_seeds(synthetic_tiny):
    _, prepared = synthetic_tiny
    dm = datamodule(prepared)
    batches = epoch_batches(dm.train_dataloader(), 0)
    assert sum(len(b) for b in batches) == len(dm.balanced.train)
    first = batches[0]
    assert first.crops.dtype == torch.uint8 and first.crops.shape[1:] == (3, 58, 58)
    assert first.epoch == 0 and [b.batch_index for b in batches] == list(range(len(batches)))
    # crops come from the cache in memory; the cache holds one array per split
    ids = torch.cat([b.object_id for b in batches])
    pool_ids = torch.as_tensor(dm.pool_index)
    cached = torch.from_numpy(prepared.load_crops("pool"))
    expected = cached[torch.searchsorted(pool_ids, ids)]
    assert torch.equal(torch.cat([b.crops for b in batches]), expected)
    # the same seed and epoch give the same batches; another epoch another order
    again = epoch_batches(datamodule(prepared).train_dataloader(), 0)
    assert all(torch.equal(a.object_id, b.object_id) for a, b in zip(batches, again))
    other = epoch_batches(dm.train_dataloader(), 1)
    assert not torch.equal(torch.cat([b.object_id for b in other]), ids)
    assert sorted(torch.cat([b.object_id for b in other]).tolist()) == sorted(ids.tolist())
    # validation and test: in order, never flagged for augmentation
    for loader in (dm.val_dataloader(), dm.test_dataloader()):
        for b in loader:
            assert b.augment is None


def test_a_box_inputs_only_head_gets_the_same_batches_without_crops(synthetic_tiny):
    _, prepared = synthetic_tiny
    with_crops = datamodule(prepared)
    box_only = datamodule(prepared, with_crops=False)
    assert box_only.crops is None  # nothing read from the crop cache
    for loader in ("train_dataloader", "val_dataloader", "test_dataloader"):
        a = epoch_batches(getattr(with_crops, loader)(), 1)
        b = epoch_batches(getattr(box_only, loader)(), 1)
        assert [x.object_id.tolist() for x in a] == [x.object_id.tolist() for x in b]
        assert all(x.crops is None and x.features is None and x.augment is None for x in b)
        assert all(torch.equal(x.box, y.box) and torch.equal(x.distance, y.distance)
                   for x, y in zip(a, b))
    # near-miss balancing scores crops: they are read for it, and still not batched
    nm = datamodule(prepared, with_crops=False, sampling=SamplingSpec("nm1", majority_size=20))
    assert nm.crops is not None
    assert np.array_equal(nm.balanced.train, datamodule(
        prepared, sampling=SamplingSpec("nm1", majority_size=20)).balanced.train)
    assert all(x.crops is None for x in epoch_batches(nm.train_dataloader(), 0))


def test_crops_are_read_at_first_use_and_once_while_unchanged(synthetic_tiny, monkeypatch):
    """A fast-path job's batches carry features and never read the crops; a later job of
    the same process reuses the crops the first read, until the crop cache changes."""
    monkeypatch.setattr(cdr.data.memo, "SETTLED_NS", 0)  # files of a moment ago kept too
    _, prepared = synthetic_tiny
    first = datamodule(prepared)
    assert first._crops is None  # set up (balanced) without them
    crops = first.crops
    assert datamodule(prepared).crops is crops
    path = prepared.crops_path("pool")
    path.write_bytes(path.read_bytes())  # rewritten: its times change
    again = datamodule(prepared).crops
    assert again is not crops and torch.equal(again, crops)


def test_augmentation_changes_minority_training_samples_only(synthetic_tiny):
    _, prepared = synthetic_tiny
    dm = datamodule(prepared, batch_size=64)
    batch = next(iter(dm.train_dataloader()))
    assert batch.augment.tolist() == (batch.cls != MAJORITY_CLASS).tolist()
    out = dm.on_after_batch_transfer(batch, 0)
    assert out.crops.dtype == torch.float32
    before = batch.crops.float() / 255
    changed = (out.crops - before).abs().flatten(1).amax(1) > 1e-6
    cars = batch.cls == MAJORITY_CLASS
    assert not changed[cars].any()  # cars are never changed
    assert changed[~cars].any()  # some minority samples are (RandomApply fires half the time)
    # the same (seed, epoch, batch) gives the same draws
    again = dm.on_after_batch_transfer(batch, 0)
    assert torch.equal(again.crops, out.crops)
    # validation batches pass through untouched
    val = next(iter(dm.val_dataloader()))
    assert dm.on_after_batch_transfer(val, 0) is val
    # augmentation off: nothing is flagged
    off = datamodule(prepared, augment=False)
    assert next(iter(off.train_dataloader())).augment is None


def test_class_weights_follow_the_protocol_counts(synthetic_tiny):
    _, prepared = synthetic_tiny
    for protocol in (AUTHORS, CLEAN):
        dm = datamodule(prepared, protocol, beta=0.99)
        np.testing.assert_allclose(dm.class_weights,
                                   effective_number_weights(dm.balanced.weight_counts, 0.99))
        present = dm.balanced.weight_counts > 0
        assert dm.class_weights.sum() == pytest.approx(present.sum())
    # [authors] counts: the whole pool before random downsampling
    table = prepared.load_table()
    pool_cls = table["cls"][table["source_split"] == "pool"]
    dm = datamodule(prepared, AUTHORS)
    assert dm.balanced.weight_counts.tolist() == np.bincount(pool_cls, minlength=7).tolist()


def test_clean_split_keeps_frames_on_one_side(synthetic_tiny, tmp_path):
    _, prepared = synthetic_tiny
    dm = datamodule(prepared, CLEAN, tmp_path=tmp_path)
    table = prepared.load_table()
    frame = table["frame_key"]
    train_frames, valid_frames = set(frame[dm.train_rows]), set(frame[dm.valid_rows])
    assert train_frames and valid_frames and not train_frames & valid_frames
    saved = json.loads((tmp_path / "split.json").read_text())
    assert not set(saved["valid"]) & set(saved["train"])
    assert set(saved["test"]) == set(np.flatnonzero(table["source_split"] == "test"))


def test_data_dependent_checks_name_the_key(synthetic_tiny):
    _, prepared = synthetic_tiny
    with pytest.raises(ValueError, match=r"^sampling.majority_size: 10000 is larger than the pool"):
        datamodule(prepared, sampling=SamplingSpec(majority_size=10_000))
    cars_only = replace(prepared)
    table = prepared.load_table()

    class CarsOnly:
        """The same prepared data with every minority object relabelled as a car."""
        def __getattr__(self, name):
            return getattr(cars_only, name)

        def load_table(self):
            t = prepared.load_table()
            t["cls"] = np.full_like(t["cls"], MAJORITY_CLASS)
            return t

    assert (table["cls"] != MAJORITY_CLASS).any()
    with pytest.raises(ValueError, match=r"^sampling.strategy: rnd needs minority-class objects"):
        datamodule(CarsOnly(), sampling=SamplingSpec(majority_size=20))


@pytest.mark.parametrize("override, message", [
    ("sampling.majority_size=-1", r"^sampling.majority_size: must be >= 0"),
    ("sampling.oversample_factor=0", r"^sampling.oversample_factor: must be >= 1"),
    ("sampling.strategy=smote", r"^sampling.strategy: must be one of"),
    ("protocol.name=mine", r"^protocol.name: must be one of"),
    ("protocol.padding=reflect", r"^protocol.padding: must be one of"),
    ("protocol.focal=kitti", r"^protocol.focal: must be one of"),
    ("protocol.centre=float64", r"^protocol.centre: must be one of"),
    ("datamodule.batch_size=0", r"^datamodule.batch_size: must be >= 1"),
    ("datamodule.num_workers=-2", r"^datamodule.num_workers: must be >= 0"),
    ("beta=1.5", r"^beta: must be in \[0, 1\)"),
    ("cfactor=-0.3", r"^crop.cfactor: must be in \(0, 1\]"),
    ("cfactor=10", r"^crop.cfactor: must be in \(0, 1\], got 10"),
    ("loss.name=huber", r"^loss.name: must be one of"),
    ("data.boxes=lidar", r"^data.boxes: must be one of"),
])
def test_invalid_settings_give_one_line(override, message, tmp_path, test_cache):
    cfg = compose("train", [override], tmp_path, test_cache)
    with pytest.raises(ConfigError, match=message) as err:
        RunSpec.from_config(cfg)
    assert "\n" not in str(err.value)


def test_specs_from_the_protocol_configs(tmp_path, test_cache):
    authors = compose("train", ["protocol=authors"], tmp_path, test_cache)
    clean = compose("train", ["protocol=clean"], tmp_path, test_cache)
    assert protocol_spec(authors.protocol) == AUTHORS
    assert protocol_spec(clean.protocol) == CLEAN
    # the crop centre flows into the crop spec, the focal lengths into the model
    assert crop_spec(authors.crop, AUTHORS).centre == "float32"
    assert crop_spec(clean.crop, CLEAN).centre == "exact"
    assert RunSpec.from_config(authors).module_kwargs([1.0] * 7)["focal"] == "fixed"
    assert RunSpec.from_config(clean).module_kwargs([1.0] * 7)["focal"] == "calib"
    assert sampling_spec(authors.sampling) == SamplingSpec()
