"""The CDR network and the LightningModule: preprocessing == crop cache, the heads, the
checkpoint without its backbone, and an overfit test of the decoders."""

from __future__ import annotations

import math
from collections import defaultdict

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from cdr.data.crops import CropSpec
from cdr.data.prepare import DataSpec, prepare
from cdr.data.readers import read_image_rgb
from cdr.models.backbone import build_backbone
from cdr.models.cdr import BOX_GEOMETRY, BOX_INPUTS, CDRNet, box_geometry
from cdr.models.checkpoint import BackboneMismatch
from cdr.training.batch import Batch, make_batch, meta_from_table
from cdr.training.module import CDRModule

TINY = {"name": "tiny_test", "widths": [8, 16, 32, 64], "depths": [1, 1, 1, 1], "layer_scale": 1.0,
        "stochastic_depth_prob": 0.0}
CROP = {"cfactor": 0.3, "rfactor": 2.0, "filter": "bicubic_aa", "padding": "clean",
        "box_norm": "frame"}


def tiny_net(decoder="base", normalize=False, **kw) -> CDRNet:
    return CDRNet(build_backbone(**TINY, freeze=False, normalize=normalize), decoder=decoder,
                  **kw)


def frame_tensor(path) -> torch.Tensor:
    return torch.from_numpy(read_image_rgb(path)).permute(2, 0, 1)[None]


@pytest.mark.parametrize("protocol", ["clean", "authors"])
def test_preprocessing_equals_the_crop_cache(kitti_object_root, tmp_path, protocol):
    crop = (CropSpec() if protocol == "clean"
            else CropSpec(padding="authors", box_norm="nominal", centre="float32"))
    prepared = prepare(DataSpec(name="k", root=str(kitti_object_root), cache_dir=str(tmp_path),
                                num_workers=0), crop)
    table, cached = prepared.load_table(), prepared.load_crops("pool")
    net = tiny_net(crop=crop)
    by_image = defaultdict(list)
    for i, image in enumerate(table["image"]):
        by_image[image].append(i)
    for image, idx in by_image.items():
        frame = frame_tensor(kitti_object_root / image)
        boxes = torch.tensor([[table[c][i] for c in ("x1", "y1", "x2", "y2")] for i in idx])
        crops = net.preprocess(frame, boxes, torch.zeros(len(idx), dtype=torch.long))
        assert crops.dtype == torch.uint8
        assert crops.numpy().tobytes() == cached[idx].tobytes(), image


def test_frames_path_equals_crops_path(kitti_object_prepared, kitti_object_root):
    table = kitti_object_prepared.load_table()
    crops = torch.from_numpy(kitti_object_prepared.load_crops("pool"))
    meta = meta_from_table(table)
    net = tiny_net().eval()
    idx = np.flatnonzero(table["frame"] == "000001")
    frame = frame_tensor(kitti_object_root / table["image"][idx[0]])
    with torch.no_grad():
        d_frames, a_frames = net.forward_frames(frame, meta["box"][idx].long(),
                                                torch.zeros(len(idx), dtype=torch.long),
                                                meta["fx"][idx], meta["fy"][idx])
        b = make_batch(meta, torch.as_tensor(idx), crops=crops[idx])
        d_crops, a_crops = net(b.box, b.frame_size, b.fx, b.fy, crops=b.crops)
    torch.testing.assert_close(d_frames, d_crops)
    torch.testing.assert_close(a_frames, a_crops)


def test_network_shape_and_heads():
    net = CDRNet(build_backbone("convnext_small"), decoder="base")
    linears = [m for m in net.regression.layers if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [
        (768, 512), (512, 256), (256, 128), (128, 64), (64, 32)]
    assert net.regression.norm.eps == 1e-6 and net.regression.norm.normalized_shape == (768,)
    assert net.output_head.out_features == 4
    u = net.uncertainty_head
    assert u.bias is None and u.weight.shape == (1, 32)
    # N(0, 1e-4): all 32 weights well inside 6σ, sample std near 1e-4
    assert u.weight.abs().max() < 6e-4 and 3e-5 < u.weight.std() < 3e-4
    assert tiny_net("dummy").output_head.out_features == 1
    # only the trainable part is optimised: the frozen backbone is not
    n_head = sum(p.numel() for p in net.trainable_parameters())
    assert n_head == sum(p.numel() for n, p in net.named_parameters()
                         if not n.startswith("backbone."))


def test_clean_normalises_with_imagenet_statistics_authors_does_not():
    torch.manual_seed(0)
    crops = torch.randint(0, 256, (2, 3, 58, 58), dtype=torch.uint8)
    raw, norm = tiny_net().eval(), tiny_net(normalize=True).eval()
    norm.load_state_dict(raw.state_dict())
    x = crops.float() / 255
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    with torch.no_grad():
        torch.testing.assert_close(raw.embed(crops), raw.backbone(x))
        torch.testing.assert_close(norm.embed(crops), raw.backbone((x - mean) / std))


def test_authors_normalise_boxes_by_the_nominal_size():
    a = torch.tensor([[1.5, 0.0, 1.5, 0.0]])
    box = torch.tensor([[100.0, 100.0, 160.0, 160.0]])
    fx, fy = torch.tensor([700.0]), torch.tensor([700.0])
    size = torch.tensor([[1224, 370]])
    clean = tiny_net(crop=CropSpec()).decode(a, box, size, fx, fy)
    authors = tiny_net(crop=CropSpec(padding="authors", box_norm="nominal")).decode(
        a, box, size, fx, fy)
    # f·X/x is the same in any normalisation: 700 · 1.5 / 60 = 17.5 either way
    torch.testing.assert_close(clean, torch.tensor([17.5]))
    torch.testing.assert_close(authors, torch.tensor([17.5]))


def test_authors_decode_with_fixed_focal_lengths_clean_with_the_calibration():
    a = torch.tensor([[1.5, 0.0, 1.6, 0.0]] * 3)
    box = torch.tensor([[100.0, 100.0, 160.0, 140.0]] * 3)
    size = torch.tensor([[1242, 375]] * 3)
    fx = torch.tensor([700.0, 721.5, 900.0])  # three cameras' calibrations
    fy = torch.tensor([690.0, 721.5, 880.0])
    authors = tiny_net(crop=CropSpec(padding="authors", box_norm="nominal"), focal="fixed")
    clean = tiny_net(focal="calib")
    # Eq. (3) with w = 60/1242, h = 40/375 and [authors] fx = 0.58, fy = 1.92 for every frame
    fixed = 0.5 * (0.58 * 1.5 / (60 / 1242) + 1.92 * 1.6 / (40 / 375))
    torch.testing.assert_close(authors.decode(a, box, size, fx, fy),
                               torch.full((3,), fixed, dtype=torch.float32))
    # [clean] the frame's own: f·X/x in pixels
    torch.testing.assert_close(clean.decode(a, box, size, fx, fy),
                               0.5 * (fx * 1.5 / 60 + fy * 1.6 / 40))
    with pytest.raises(ValueError, match="^focal: must be one of"):
        tiny_net(focal="kitti")


# ---- LightningModule ------------------------------------------------------------------------

def module(backbone=None, **kw) -> CDRModule:
    args = {"backbone": backbone or {**TINY, "freeze": False}, "crop": CROP,
            "class_weights": [1.0, 2.0, 0.5, 0.0, 0.0, 3.0, 1.5], **kw}
    return CDRModule(**args)


def random_batches(n_batches=3, size=16, seed=0) -> list[Batch]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for b in range(n_batches):
        x1 = torch.randint(0, 1100, (size,), generator=g).float()
        y1 = torch.randint(100, 250, (size,), generator=g).float()
        wh = torch.randint(20, 100, (size, 2), generator=g).float()
        out.append(Batch(
            box=torch.stack([x1, y1, x1 + wh[:, 0], y1 + wh[:, 1]], 1),
            frame_size=torch.tensor([[1242, 375]]).expand(size, 2).clone(),
            fx=torch.full((size,), 721.5), fy=torch.full((size,), 721.5),
            cls=torch.tensor([0, 1, 2, 5, 6, 2, 2, 2] * (size // 8)),
            distance=torch.rand(size, generator=g) * 70 + 5,
            baseline=torch.rand(size, generator=g) * 70 + 5,
            object_id=torch.arange(b * size, (b + 1) * size),
            crops=torch.randint(0, 256, (size, 3, 58, 58), dtype=torch.uint8, generator=g)))
    return out


def loader(batches: list[Batch]) -> DataLoader:
    return DataLoader(range(len(batches)), batch_size=None, collate_fn=lambda i: batches[i])


def trainer(tmp_path, **kw) -> L.Trainer:
    return L.Trainer(default_root_dir=tmp_path, accelerator="cpu", logger=False,
                     enable_progress_bar=False, enable_model_summary=False, **kw)


def test_class_weights_are_a_buffer_in_the_checkpoint(tmp_path):
    m = module()
    assert "class_weights" in dict(m.named_buffers())
    t = trainer(tmp_path, max_steps=1, enable_checkpointing=False)
    t.fit(m, loader(random_batches(1)))
    t.save_checkpoint(tmp_path / "m.ckpt")
    ckpt = torch.load(tmp_path / "m.ckpt", weights_only=False)
    torch.testing.assert_close(ckpt["state_dict"]["class_weights"],
                               torch.tensor([1.0, 2.0, 0.5, 0.0, 0.0, 3.0, 1.5]))
    assert ckpt["cdr"]["class_table"]["names"][2] == "car"
    assert ckpt["cdr"]["net"]["crop_side"] == 58
    assert ckpt["hyper_parameters"]["loss"] == "wkld"


def test_checkpoint_without_backbone(tmp_path):
    # a frozen backbone from a weights file: the checkpoint keeps only its identity
    weights = tmp_path / "tiny.pth"
    torch.manual_seed(3)
    torch.save({f"features.{k}": v for k, v in build_backbone(**TINY).net.features.state_dict()
                .items()}, weights)
    bb = {**TINY, "weights": str(weights), "freeze": True, "train_mode": "eval"}
    m = module(bb, save_backbone=False)
    t = trainer(tmp_path, max_steps=2, enable_checkpointing=False)
    t.fit(m, loader(random_batches(2)))
    t.save_checkpoint(tmp_path / "m.ckpt")
    ckpt = torch.load(tmp_path / "m.ckpt", weights_only=False)
    assert not any(k.startswith("net.backbone.") for k in ckpt["state_dict"])
    m.hparams.save_backbone = True
    t.save_checkpoint(tmp_path / "with_backbone.ckpt")
    m.hparams.save_backbone = False
    backbone_bytes = sum(p.numel() for p in m.net.backbone.parameters()) * 4
    saved = (tmp_path / "with_backbone.ckpt").stat().st_size - (tmp_path / "m.ckpt").stat().st_size
    assert saved >= 0.95 * backbone_bytes

    reloaded = CDRModule.load_from_checkpoint(tmp_path / "m.ckpt").eval()
    m.eval()
    b = random_batches(1, seed=5)[0]
    with torch.no_grad():
        torch.testing.assert_close(reloaded(b)[0], m(b)[0])

    # other weights under the same file name: refused
    state = torch.load(weights)
    state = {k: v + 0.01 for k, v in state.items()}
    torch.save(state, weights)
    with pytest.raises(BackboneMismatch, match="backbone weights"):
        CDRModule.load_from_checkpoint(tmp_path / "m.ckpt")


def test_focal_mode_is_kept_in_the_checkpoint_and_old_checkpoints_load_as_calib(tmp_path):
    m = module(focal="fixed")
    t = trainer(tmp_path, max_steps=1, enable_checkpointing=False)
    t.fit(m, loader(random_batches(1)))
    t.save_checkpoint(tmp_path / "m.ckpt")
    assert CDRModule.load_from_checkpoint(tmp_path / "m.ckpt").net.focal == "fixed"
    # a checkpoint from before the switch: no `focal` hyperparameter, decoded as it was trained
    ckpt = torch.load(tmp_path / "m.ckpt", weights_only=False)
    del ckpt["hyper_parameters"]["focal"]
    torch.save(ckpt, tmp_path / "old.ckpt")
    assert CDRModule.load_from_checkpoint(tmp_path / "old.ckpt").net.focal == "calib"


def test_box_geometry_by_hand():
    # a 1000x400 frame, a box (100, 150)-(300, 250), normalised by the frame
    box = torch.tensor([[100.0, 150.0, 300.0, 250.0], [0.0, 10.0, 50.0, 399.0]])
    size = torch.tensor([[1000, 400], [1000, 400]])
    g = box_geometry(box, size.float(), size)
    assert g[0].tolist() == pytest.approx([math.log(0.2), math.log(0.25), -0.3, 0.125, 0.0])
    assert g[1, 4] == 1.0  # touches the left edge: a truncated object
    assert g.shape == (2, len(BOX_GEOMETRY))


def test_box_inputs_reach_the_head_only_when_asked():
    torch.manual_seed(0)
    features = torch.randn(1, 64).repeat(2, 1)
    # two boxes of the same size at other places: same features, same w and h for the decoder
    box = torch.tensor([[100.0, 150.0, 300.0, 250.0], [600.0, 200.0, 800.0, 300.0]])
    size = torch.tensor([[1242, 375], [1242, 375]])
    f = torch.full((2,), 720.0)
    plain = tiny_net()
    assert plain.regression.layers[0].in_features == 64
    d, _ = plain(box, size, f, f, features=features)
    assert d[0] == d[1]  # the paper's head sees the features only
    with_box = tiny_net(box_inputs=True)
    assert with_box.regression.layers[0].in_features == 64 + len(BOX_INPUTS)
    with pytest.raises(ValueError, match="takes each box's class"):
        with_box(box, size, f, f, features=features)
    cls = torch.tensor([2, 2])
    d, _ = with_box(box, size, f, f, features=features, cls=cls)
    assert d[0] != d[1]
    # the class is an input too: the same box as another class gets another distance
    box_same = box[:1].repeat(2, 1)
    d, _ = with_box(box_same, size, f, f, features=features, cls=torch.tensor([0, 2]))
    assert d[0] != d[1]
    assert with_box.describe()["box_inputs"] is True


def test_a_head_without_image_features_sees_the_box_inputs_alone():
    net = tiny_net(box_inputs=True, image_features=False)
    assert net.regression.layers[0].in_features == len(BOX_INPUTS)
    box = torch.tensor([[100.0, 150.0, 300.0, 250.0]]).repeat(2, 1)
    size = torch.tensor([[1242, 375], [1242, 375]])
    f = torch.full((2,), 720.0)
    crops = torch.randint(0, 256, (2, 3, 58, 58), dtype=torch.uint8)  # two different crops
    d, _ = net(box, size, f, f, crops=crops, cls=torch.tensor([2, 2]))
    assert d[0] == d[1]
    # it needs no crops at all (the DataModule gives it none: with_crops=False)
    assert torch.equal(net(box, size, f, f, cls=torch.tensor([2, 2]))[0], d)
    assert net.describe()["image_features"] is False
    with pytest.raises(ValueError, match="needs model.box_inputs=true"):
        tiny_net(image_features=False)


def test_box_inputs_are_kept_in_the_checkpoint_and_old_checkpoints_load_without(tmp_path):
    m = module(box_inputs=True)
    t = trainer(tmp_path, max_steps=1, enable_checkpointing=False)
    t.fit(m, loader(random_batches(1)))
    t.save_checkpoint(tmp_path / "m.ckpt")
    assert CDRModule.load_from_checkpoint(tmp_path / "m.ckpt").net.box_inputs is True
    ckpt = torch.load(tmp_path / "m.ckpt", weights_only=False)
    del ckpt["hyper_parameters"]["box_inputs"]
    state = ckpt["state_dict"]
    first = "net.regression.layers.0.weight"
    state[first] = state[first][:, :-len(BOX_INPUTS)]  # as a paper-head checkpoint has it
    torch.save(ckpt, tmp_path / "old.ckpt")
    assert CDRModule.load_from_checkpoint(tmp_path / "old.ckpt").net.box_inputs is False


def test_validation_loss_uses_the_training_weights(tmp_path):
    m = module(loss="mse")
    b = random_batches(1)[0]
    loss, pred, _ = m.model_step(b)
    w = m.class_weights[b.cls]
    expected = (w * ((pred - b.distance) / 80) ** 2).mean()
    torch.testing.assert_close(loss, expected)


def test_test_epoch_collects_predictions_and_metrics(tmp_path):
    m = module()
    batches = random_batches(2)
    trainer(tmp_path).test(m, loader(batches))
    rows = m.test_predictions
    assert rows["object_id"].tolist() == list(range(32))
    assert m.test_results["n"] == 32 and "sigma" in m.test_results
    assert torch.isfinite(rows["sigma"]).all()
    # the sigma of an untrained WKLD model: α ≈ 0 -> σ ≈ d_max = 80 m
    assert rows["sigma"].mean().item() == pytest.approx(80, rel=0.05)
    mse = module(loss="mse")
    trainer(tmp_path).test(mse, loader(batches))
    assert "sigma" not in mse.test_results and torch.isnan(mse.test_predictions["sigma"]).all()


# ---- overfit: the base decoder learns the pinhole relation ------------------------------------

HEIGHTS = {0: 1.75, 2: 1.5, 6: 3.2}  # metres, by class
ASPECTS = {0: 0.4, 2: 1.6, 6: 1.2}  # width / height
COLOURS = {0: (220, 40, 40), 2: (40, 40, 220), 6: (40, 200, 40)}
HALF = 19  # crops at cfactor 0.2: 2 * ceil(0.2 * 187 / 2) = 38 px, cheap to train on


def pinhole_set(n=128, seed=0) -> Batch:
    """Objects of three classes with fixed real sizes at 5-60 m, seen by a 721-px camera.
    Each crop shows the object's box (halved: working resolution) in its class colour on
    grey: what a crop of a real frame would show of a flat object."""
    rng = np.random.default_rng(seed)
    cls = rng.choice(list(HEIGHTS), size=n)
    dist = rng.uniform(5, 60, size=n)
    f = 721.5
    h_px = np.array([f * HEIGHTS[c] / d for c, d in zip(cls, dist)])
    w_px = h_px * np.array([ASPECTS[c] for c in cls])
    cx, cy = rng.uniform(200, 1000, n), rng.uniform(150, 220, n)
    crops = np.full((n, 3, 2 * HALF, 2 * HALF), 128, dtype=np.uint8)
    for i in range(n):
        hh = max(1, min(HALF, round(h_px[i] / 4)))
        hw = max(1, min(HALF, round(w_px[i] / 4)))
        crops[i, :, HALF - hh:HALF + hh, HALF - hw:HALF + hw] = np.array(
            COLOURS[cls[i]])[:, None, None]
    box = np.stack([cx - w_px / 2, cy - h_px / 2, cx + w_px / 2, cy + h_px / 2], 1)
    return Batch(box=torch.tensor(box, dtype=torch.float32),
                 frame_size=torch.tensor([[1242, 375]]).expand(n, 2).clone(),
                 fx=torch.full((n,), f), fy=torch.full((n,), f), cls=torch.tensor(cls),
                 distance=torch.tensor(dist, dtype=torch.float32),
                 baseline=torch.full((n,), float("nan")), object_id=torch.arange(n),
                 crops=torch.from_numpy(crops))


def train_mae(decoder: str, data: Batch, steps=250) -> float:
    torch.manual_seed(0)
    m = module(decoder=decoder, loss="mse", lr=3e-3, class_weights=[1.0] * 7,
               crop={**CROP, "cfactor": 0.2})
    opt = m.configure_optimizers()
    m.train()
    for _ in range(steps):
        opt.zero_grad()
        m.model_step(data)[0].backward()
        opt.step()
    m.eval()
    with torch.no_grad():
        return (m(data)[0] - data.distance).abs().mean().item()


@pytest.mark.slow  # three overfitting runs: ≈ 14 s; the default suite stays under 5 min
def test_base_decoder_overfits_far_better_than_dummy():
    # a fixed budget of 250 full-batch steps on 128 objects, a tiny backbone trained too
    data = pinhole_set()
    class_mean = torch.zeros_like(data.distance)
    for c in HEIGHTS:
        sel = data.cls == c
        class_mean[sel] = data.distance[sel].mean()
    mae_class_mean = (class_mean - data.distance).abs().mean().item()
    mae_base, mae_dummy = train_mae("base", data), train_mae("dummy", data)
    assert mae_class_mean > 10  # distances 5-60 m: a per-class constant is far off
    assert mae_base < 0.25 * mae_dummy and mae_base < 0.25 * mae_class_mean
    assert math.isfinite(mae_dummy)


def test_feature_dropout_drops_features_in_training_only_and_never_the_box_inputs():
    from cdr.models.cdr import RegressionBlock

    torch.manual_seed(0)
    features, extra = torch.randn(64, 4) + 3.0, torch.randn(64, 2)
    block = RegressionBlock(4, (1,), extra_dim=2, feature_dropout=0.5)
    first = block.layers[0]
    with torch.no_grad():
        first.bias.zero_()
        first.weight.copy_(torch.tensor([[0.0, 0.0, 0.0, 0.0, 1.0, 1.0]]))  # box inputs only
    block.train()
    assert torch.equal(block(features, extra), block.eval()(features, extra))
    with torch.no_grad():
        first.weight.copy_(torch.tensor([[1.0, 1.0, 1.0, 1.0, 0.0, 0.0]]))  # features only
    plain = RegressionBlock(4, (1,), extra_dim=2)
    plain.load_state_dict(block.state_dict())
    assert torch.equal(block.eval()(features, extra), plain.eval()(features, extra))
    assert not torch.equal(block.train()(features, extra), plain.train()(features, extra))
    with pytest.raises(ValueError, match="model.feature_dropout"):
        RegressionBlock(4, (1,), feature_dropout=1.0)
