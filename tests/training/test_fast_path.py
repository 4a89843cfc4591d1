"""The fast path: features computed once, fast == exact without augmentation, the store's
key, and the K views."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from conftest import compose

import cdr.data.memo
from cdr.classes import MAJORITY_CLASS
from cdr.experiment.run import run
from cdr.method.balancing import SamplingSpec
from cdr.method.protocol import ProtocolSpec
from cdr.models.backbone import Backbone, build_backbone
from cdr.models.cdr import CDRNet
from cdr.training.datamodule import CDRDataModule
from cdr.training.features import feature_store

TINY = {"name": "tiny_frozen", "widths": [8, 16, 32, 64], "depths": [1, 1, 1, 1],
        "stochastic_depth_prob": 0.3, "layer_scale": 1.0}
CLEAN = ProtocolSpec("clean", "clean", "frame", True, "eval", "clean", "copy", "clean", "clean",
                     "exact", "calib")


def frozen_net(train_mode="eval", seed=0, normalize=False) -> CDRNet:
    torch.manual_seed(seed)
    return CDRNet(build_backbone(**TINY, freeze=True, train_mode=train_mode,
                                 normalize=normalize))


class CountForwards:
    def __init__(self, monkeypatch):
        self.calls = 0
        original = Backbone.forward

        def counting(backbone, x):
            self.calls += len(x)
            return original(backbone, x)

        monkeypatch.setattr(Backbone, "forward", counting)


def test_store_is_reused_and_rebuilt_when_its_key_changes(synthetic_tiny, monkeypatch):
    _, prepared = synthetic_tiny
    n = len(prepared.load_table())
    count = CountForwards(monkeypatch)
    net = frozen_net()
    first = feature_store(prepared, net, views=1, progress=False)
    assert first.built and count.calls == n and first.train is None
    again = feature_store(prepared, net, views=1, progress=False)
    assert not again.built and count.calls == n and torch.equal(again.eval, first.eval)
    # every part of the key rebuilds: views, normalisation, other weights, train mode
    for changed in (dict(views=3), dict(net=frozen_net(normalize=True)),
                    dict(net=frozen_net(seed=1)), dict(net=frozen_net("authors"))):
        before = count.calls
        store = feature_store(prepared, changed.get("net", net), views=changed.get("views", 1),
                              progress=False)
        assert store.built and count.calls > before
        assert store.path != first.path


def test_a_store_damaged_between_two_jobs_of_one_process_is_rebuilt(synthetic_tiny,
                                                                    monkeypatch):
    """A store checked and loaded once is neither checked nor read again while its files are
    unchanged; one changed after that (same size, its time put back) is rebuilt."""
    monkeypatch.setattr(cdr.data.memo, "SETTLED_NS", 0)  # files of a moment ago kept too
    _, prepared = synthetic_tiny
    net = frozen_net(seed=7)
    built = feature_store(prepared, net, views=1, progress=False)
    loads = []
    real = np.load
    monkeypatch.setattr(np, "load", lambda path, **k: loads.append(path.name) or real(
        path, **k))
    first = feature_store(prepared, net, views=1, progress=False)
    again = feature_store(prepared, net, views=1, progress=False)
    # the arrays the build loaded: checked (a stat call a file), not read again
    assert not first.built and not again.built and again.eval is built.eval and loads == []
    path = built.path / "eval.npy"
    st, data = path.stat(), bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    with open(path, "r+b") as f:
        f.write(bytes(data))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    rebuilt = feature_store(prepared, net, views=1, progress=False)
    assert rebuilt.built and torch.equal(rebuilt.eval, built.eval) and "eval.npy" in loads


def test_an_interrupted_store_build_resumes_and_equals_an_uninterrupted_one(synthetic_tiny,
                                                                           monkeypatch):
    _, prepared = synthetic_tiny
    table = prepared.load_table()
    n, n_pool = len(table), int((table["source_split"] == "pool").sum())
    # authors: stochastic depth on in every view, so the draws of each view must be resumable
    def clear(path):
        for f in path.iterdir():
            f.unlink()

    # an uninterrupted build by this code (a store another test or run left is cleared first)
    clear(feature_store(prepared, frozen_net("authors"), views=3, progress=False).path)
    whole = feature_store(prepared, frozen_net("authors"), views=3, progress=False)
    assert whole.built
    eval_features, train_features = whole.eval.clone(), whole.train.clone()
    clear(whole.path)

    count = CountForwards(monkeypatch)
    original = Backbone.forward

    def interrupted(backbone, x):
        if count.calls >= n + n_pool:  # eval features and view 0 are done, view 1 starts
            raise KeyboardInterrupt
        return original(backbone, x)

    monkeypatch.setattr(Backbone, "forward", interrupted)
    with pytest.raises(KeyboardInterrupt):
        feature_store(prepared, frozen_net("authors"), views=3, progress=False)
    kept = sorted(f.name for f in whole.path.glob("*.npy"))
    assert kept == ["eval.npy", "view-0.npy"] and not (whole.path / "done.json").exists()

    count = CountForwards(monkeypatch)
    resumed = feature_store(prepared, frozen_net("authors"), views=3, progress=False)
    assert resumed.built and count.calls == 2 * n_pool  # only views 1 and 2
    assert torch.equal(resumed.eval, eval_features)
    assert torch.equal(resumed.train, train_features)
    assert not list(resumed.path.glob("view-*.npy"))


def test_k_views(synthetic_tiny):
    _, prepared = synthetic_tiny
    table = prepared.load_table()
    minority = (table["cls"] != MAJORITY_CLASS) & (table["source_split"] == "pool")
    cars = (table["cls"] == MAJORITY_CLASS) & (table["source_split"] == "pool")
    store = feature_store(prepared, frozen_net(), views=4, progress=False)
    assert store.n_views[torch.as_tensor(minority)].eq(4).all()
    assert store.n_views[torch.as_tensor(cars)].eq(1).all()
    for row in np.flatnonzero(minority):
        views = store.train[row]
        # view 0 is the un-augmented eval feature; the 4 views are distinct (RandomApply
        # fires with p = 0.5 per view, so for a row where it never fires two views may match;
        # the seed fixes the draws, and every minority row here differs in at least one pair)
        assert torch.equal(views[0], store.eval[row])
        assert len({tuple(v.tolist()) for v in views}) >= 2
    # authors: stochastic depth on in every training view, cars too
    # (the tiny backbone's four blocks drop with p = 0, 0.1, 0.2, 0.3: half the forwards drop
    # nothing, yet even those differ from eval mode, which does not rescale the survivors
    # by 1 / (1 - p))
    authors = feature_store(prepared, frozen_net("authors"), views=3, progress=False)
    car_rows = np.flatnonzero(cars)
    assert authors.n_views[torch.as_tensor(cars)].eq(3).all()
    distinct = [len({tuple(v.tolist()) for v in authors.train[r]}) for r in car_rows]
    assert np.mean([d > 1 for d in distinct]) > 0.5
    differs = [not torch.equal(authors.train[r, 0], authors.eval[r]) for r in car_rows]
    assert all(differs)


def test_the_served_view_varies_between_epochs(synthetic_tiny):
    _, prepared = synthetic_tiny
    store = feature_store(prepared, frozen_net(), views=4, progress=False)
    dm = CDRDataModule(prepared, CLEAN, SamplingSpec(majority_size=20), batch_size=64,
                       features=store)
    dm.setup("fit")
    loader = dm.train_dataloader()
    served = []
    for epoch in range(4):
        loader.batch_sampler.sampler.set_epoch(epoch)
        batch = next(iter(loader))
        assert batch.crops is None and batch.features.dtype == torch.float16
        order = batch.object_id.argsort()
        served.append((batch.object_id[order], batch.features[order]))
    ids = served[0][0]
    assert all(torch.equal(s[0], ids) for s in served)  # one batch: all rows every epoch
    minority = torch.as_tensor(dm.meta["cls"][ids] != MAJORITY_CLASS)
    stacked = torch.stack([s[1] for s in served])  # (epochs, rows, C)
    varies = (stacked != stacked[:1]).flatten(2).any(2).any(0)
    assert varies[minority].any() and not varies[~minority].any()


def fast_vs_exact(tmp_path, cache, fast: bool, backbone=("experiment=demo_convnext",)):
    cfg = compose("train", [
        *backbone, "data=synthetic_tiny", "protocol=clean", "sampling.majority_size=20",
        "datamodule.augment=false", "backbone.freeze=true", "protocol.train_mode=eval",
        f"fast_path={str(fast).lower()}", "trainer.max_epochs=3", "logger=none",
        "trainer.enable_progress_bar=false", "callbacks.early_stopping=null"],
        tmp_path / ("fast" if fast else "exact"), cache)
    run(cfg)
    return json.loads((tmp_path / ("fast" if fast else "exact") / "run" / "metrics.json")
                      .read_text())


#: the demo's frozen EfficientNet-Lite0 (random weights: offline and fast), crops upscaled
LITE = ("experiment=demo", "backbone.pretrained=false", "backbone.input_size=116")


@pytest.mark.parametrize("backbone", [
    pytest.param(("experiment=demo_convnext",), id="convnext"),
    # about 25 s on an idle two-core machine
    pytest.param(LITE, id="efficientnet_lite0", marks=pytest.mark.slow)])
def test_fast_and_exact_paths_agree(tmp_path, test_cache, backbone):
    fast, exact = (fast_vs_exact(tmp_path, test_cache, f, backbone) for f in (True, False))
    assert fast["run"]["fast_path"] and not exact["run"]["fast_path"]
    # the same model, seed and batches; the only difference is float16 storage of features
    a, b = fast["metrics"], exact["metrics"]
    assert a["n"] == b["n"] > 0
    assert a["mae_weighted"] == pytest.approx(b["mae_weighted"], rel=2e-3)
    for c in a["per_class"]:
        assert a["per_class"][c]["mae"] == pytest.approx(b["per_class"][c]["mae"], rel=2e-3)
    va = fast["run"]["optimized_metric"]["val/mae_weighted"]
    vb = exact["run"]["optimized_metric"]["val/mae_weighted"]
    assert va == pytest.approx(vb, rel=2e-3)
    # the priors do not depend on the path: the same training heights, the same objects
    assert a["prior"] == b["prior"] and a["prior_kitti"] == b["prior_kitti"]
