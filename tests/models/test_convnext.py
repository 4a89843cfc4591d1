"""ConvNeXt and the backbone wrapper against torchvision's names, shapes and outputs
(../shared/golden, made by make_golden.py there), without torchvision."""

from __future__ import annotations

import inspect
import json
import urllib.error
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from torch import nn
from torch.utils.data import DataLoader, TensorDataset

from cdr.models import backbone as backbone_module
from cdr.models.backbone import (
    WeightsError,
    build_backbone,
    read_weights_file,
    to_torchvision,
)
from cdr.models.convnext import PRESETS, ConvNeXt, StochasticDepth

ROOT = Path(__file__).resolve().parents[2]
# the configuration of convnext_tiny_forward.npz (golden/README.md)
GOLDEN = dict(widths=(16, 32, 64, 128), depths=(1, 1, 2, 1), stochastic_depth_prob=0.0,
              layer_scale=1e-6)
GOLDEN_CLASSES = 10
# a small custom ConvNeXt with stochastic depth, for the freezing tests
SMALL = dict(name="probe", widths=(8, 16, 32, 64), depths=(1, 1, 2, 1),
             stochastic_depth_prob=0.5)


def _listing(golden_dir: Path, source: str) -> dict[str, dict[str, list[int]]]:
    return json.loads((golden_dir / f"convnext_{source}_keys.json").read_text())


@pytest.fixture(scope="module")
def golden(golden_dir):
    arrays = np.load(golden_dir / "convnext_tiny_forward.npz")
    params = {k.removeprefix("param/"): torch.from_numpy(arrays[k])
              for k in arrays.files if k.startswith("param/")}
    return params, torch.from_numpy(arrays["input"]), arrays["pooled"], arrays["logits"]


def _as_format(torchvision_state: dict, fmt: str) -> dict:
    """A torchvision-named ConvNeXt state dict renamed into the official or timm layout
    (as the golden key listings show them)."""
    official = fmt == "official"
    block = ({"0": "dwconv", "2": "norm", "3": "pwconv1", "5": "pwconv2"} if official
             else {"0": "conv_dw", "2": "norm", "3": "mlp.fc1", "5": "mlp.fc2"})
    head = {"0": "norm", "2": "head"} if official else {"0": "head.norm", "2": "head.fc"}
    out = {}
    for key, value in torchvision_state.items():
        parts = key.split(".")
        if parts[0] == "classifier":
            out[f"{head[parts[1]]}.{parts[2]}"] = value
        elif int(parts[1]) % 2 == 0:  # features.0 is the stem, features.2s downsamples to stage s
            stage, rest = int(parts[1]) // 2, ".".join(parts[2:])
            if official:
                out[f"downsample_layers.{stage}.{rest}"] = value
            else:
                out[f"stem.{rest}" if stage == 0 else f"stages.{stage}.downsample.{rest}"] = value
        else:  # features.2s+1.b: block b of stage s
            stage, index = (int(parts[1]) - 1) // 2, parts[2]
            prefix = f"stages.{stage}.{index}" if official else f"stages.{stage}.blocks.{index}"
            if parts[3] == "layer_scale":
                out[f"{prefix}.gamma"] = value.reshape(-1)
            else:
                out[f"{prefix}.{block[parts[4]]}.{parts[5]}"] = value
    return out


# --- architecture -------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(PRESETS))
def test_presets_have_torchvisions_names_and_shapes(golden_dir, name):
    preset = PRESETS[name]
    with torch.device("meta"):  # names and shapes only: no memory, no init
        net = ConvNeXt(preset.widths, preset.depths, preset.stochastic_depth_prob)
    shapes = {k: list(v.shape) for k, v in net.state_dict().items()}
    assert shapes == _listing(golden_dir, "torchvision")[name]


def test_small_counts():
    preset = PRESETS["convnext_small"]
    with torch.device("meta"):
        net = ConvNeXt(preset.widths, preset.depths, preset.stochastic_depth_prob)
    assert len(net.state_dict()) == 344
    assert sum(p.numel() for p in net.parameters()) == 50_223_688


@pytest.mark.parametrize(("name", "rate"), [("convnext_tiny", 0.1), ("convnext_small", 0.4),
                                            ("convnext_base", 0.5)])
def test_stochastic_depth_rises_linearly_to_torchvisions_default(name, rate):
    preset = PRESETS[name]
    with torch.device("meta"):
        net = ConvNeXt(preset.widths, preset.depths, preset.stochastic_depth_prob)
    rates = [m.p for m in net.modules() if isinstance(m, StochasticDepth)]
    assert len(rates) == sum(preset.depths)
    assert rates == pytest.approx(np.linspace(0.0, rate, len(rates)).tolist())


def test_stochastic_depth_drops_whole_samples_and_rescales():
    drop = StochasticDepth(0.25).train()
    torch.manual_seed(0)
    out = drop(torch.ones(4000, 2, 3, 3))
    per_sample = out.flatten(1)
    assert torch.all(per_sample == per_sample[:, :1])  # one decision per sample
    assert per_sample[:, 0].unique().tolist() == pytest.approx([0.0, 1 / 0.75])
    assert (per_sample[:, 0] > 0).float().mean().item() == pytest.approx(0.75, abs=0.03)
    assert torch.equal(drop.eval()(torch.ones(3, 2)), torch.ones(3, 2))


@pytest.mark.parametrize("channels_last", [False, True])
def test_reproduces_torchvisions_forward(golden, channels_last):
    params, x, pooled, logits = golden
    net = ConvNeXt(**GOLDEN, num_classes=GOLDEN_CLASSES)
    net.load_state_dict(params, strict=True)
    net.eval()
    if channels_last:
        net, x = net.to(memory_format=torch.channels_last), x.to(memory_format=torch.channels_last)
    with torch.no_grad():
        np.testing.assert_allclose(net.pooled(x).numpy(), pooled, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(net(x).numpy(), logits, rtol=1e-5, atol=1e-5)


# --- weight formats -----------------------------------------------------------------------

@pytest.mark.parametrize("source", ["official", "timm"])
@pytest.mark.parametrize("name", list(PRESETS))
def test_mapping_turns_listings_into_torchvisions(golden_dir, source, name):
    state = {k: torch.empty(shape, device="meta")
             for k, shape in _listing(golden_dir, source)[name].items()}
    mapped, fmt = to_torchvision(state)
    assert fmt == source
    assert {k: list(v.shape) for k, v in mapped.items()} == \
        _listing(golden_dir, "torchvision")[name]


@pytest.mark.parametrize("fmt", ["torchvision", "official", "timm"])
def test_weights_file_in_each_format_gives_torchvisions_features(golden, golden_dir, tmp_path,
                                                                 fmt):
    params, x, pooled, _ = golden
    state = params if fmt == "torchvision" else _as_format(params, fmt)
    # the renamed keys are real names of that format (golden depths fit inside tiny's)
    assert state.keys() <= _listing(golden_dir, fmt)["convnext_tiny"].keys()
    path = tmp_path / f"{fmt}.pth"
    torch.save({"model": state} if fmt == "official" else state, path)

    backbone = build_backbone(name="golden", **GOLDEN, weights=path, freeze=True,
                              train_mode="eval")
    assert backbone.out_dim == 128
    assert backbone.source == f"{path} ({fmt} format)"
    with torch.no_grad():
        np.testing.assert_allclose(backbone(x).numpy(), pooled, rtol=1e-5, atol=1e-5)


def test_weights_hash_depends_on_values_not_format(golden, tmp_path):
    params = golden[0]
    torch.save(params, tmp_path / "tv.pth")
    torch.save({"model": _as_format(params, "official")}, tmp_path / "official.pth")
    changed = dict(params, **{"features.0.0.bias": params["features.0.0.bias"] + 1e-3})
    torch.save(changed, tmp_path / "changed.pth")
    hashes = [build_backbone(name="golden", **GOLDEN, weights=tmp_path / f).weights_hash
              for f in ("tv.pth", "official.pth", "changed.pth")]
    assert len(hashes[0]) == 16 and int(hashes[0], 16) >= 0
    assert hashes[0] == hashes[1] != hashes[2]


def test_random_init_hash_is_of_the_tensors():
    def random_hash(seed):
        torch.manual_seed(seed)
        return build_backbone(**SMALL).weights_hash

    assert random_hash(0) == random_hash(0) != random_hash(1)
    assert build_backbone(**SMALL).source == "random init"


def _check_one_line(err: pytest.ExceptionInfo, *parts: str) -> None:
    message = str(err.value)
    assert "\n" not in message
    for part in parts:
        assert part in message


def test_weights_file_problems_name_the_file(golden, tmp_path):
    params = golden[0]
    missing = tmp_path / "absent.pth"
    with pytest.raises(WeightsError) as err:
        read_weights_file(missing)
    _check_one_line(err, str(missing), "no such")

    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError) as err:
        read_weights_file(garbage)
    _check_one_line(err, str(garbage), "not a readable")

    foreign = tmp_path / "foreign.pth"
    torch.save({"conv.weight": torch.zeros(1)}, foreign)
    with pytest.raises(WeightsError) as err:
        read_weights_file(foreign)
    _check_one_line(err, str(foreign), "not a ConvNeXt", "conv.weight")

    odd = tmp_path / "odd.pth"
    torch.save(dict(_as_format(params, "timm"), **{"stages.0.blocks.0.extra": torch.zeros(1)}),
               odd)
    with pytest.raises(WeightsError) as err:
        read_weights_file(odd)
    _check_one_line(err, str(odd), "timm", "stages.0.blocks.0.extra")

    fine = tmp_path / "golden.pth"
    torch.save(params, fine)
    with pytest.raises(WeightsError) as err:
        build_backbone(name="wider", widths=(16, 32, 64, 256), depths=(1, 1, 2, 1), weights=fine)
    _check_one_line(err, str(fine), "features.6.1.weight", "(128, 64, 2, 2)", "(256, 64, 2, 2)")
    with pytest.raises(WeightsError) as err:
        build_backbone(name="shallower", widths=(16, 32, 64, 128), depths=(1, 1, 1, 1),
                       weights=fine)
    _check_one_line(err, str(fine), "9 unexpected", "features.5.1.")


# --- pretrained download ------------------------------------------------------------------

def test_offline_pretrained_fails_at_start_naming_file_and_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    asked = []

    def offline(url, dst, *args, **kwargs):
        asked.append(url)
        raise urllib.error.URLError("[Errno -3] Temporary failure in name resolution")

    def no_build(*args, **kwargs):
        raise AssertionError("the network was built before the weights were found")

    monkeypatch.setattr(torch.hub, "download_url_to_file", offline)
    monkeypatch.setattr(backbone_module, "ConvNeXt", no_build)
    with pytest.raises(WeightsError) as err:
        build_backbone(name="convnext_small", pretrained=True)
    assert asked == ["https://download.pytorch.org/models/convnext_small-0c510722.pth"]
    _check_one_line(err, "convnext_small-0c510722.pth", str(tmp_path / "hub" / "checkpoints"))


def test_pretrained_downloads_into_the_hub_cache_once(golden_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    # a file laid out as torchvision's convnext_tiny checkpoint, from the golden listing
    listing = _listing(golden_dir, "torchvision")["convnext_tiny"]
    state = {k: torch.full(shape, 0.01) for k, shape in listing.items()}
    downloads = []

    def fake_download(url, dst, hash_prefix=None, progress=True):
        downloads.append((url, hash_prefix))
        torch.save(state, dst)

    monkeypatch.setattr(torch.hub, "download_url_to_file", fake_download)
    first = build_backbone(name="convnext_tiny", pretrained=True)
    second = build_backbone(name="convnext_tiny", pretrained=True)
    cached = tmp_path / "hub" / "checkpoints" / "convnext_tiny-983f1562.pth"
    assert downloads == [("https://download.pytorch.org/models/convnext_tiny-983f1562.pth",
                          "983f1562")]
    assert cached.is_file() and str(cached) in first.source and "IMAGENET1K_V1" in first.source
    assert first.weights_hash == second.weights_hash
    assert all(torch.all(v == 0.01) for v in first.net.state_dict().values())


# --- freezing and train modes -------------------------------------------------------------

class _Probe(L.LightningModule):
    """A backbone with a trainable head; records the backbone's mode and whether two forwards
    of one batch agree, in training and in validation."""

    def __init__(self, backbone: nn.Module):
        super().__init__()
        self.backbone = backbone
        self.head = nn.Linear(backbone.out_dim, 1)
        self.seen = {"train": [], "val": []}

    def _step(self, batch, stage):
        (x,) = batch
        first, second = self.backbone(x), self.backbone(x)
        modes = {m.training for m in self.backbone.modules()}
        self.seen[stage].append((modes, torch.equal(first, second)))
        return self.head(first).square().mean()

    def training_step(self, batch, batch_idx):
        return self._step(batch, "train")

    def validation_step(self, batch, batch_idx):
        self._step(batch, "val")

    def configure_optimizers(self):
        # every parameter, as a careless caller would: freezing must hold by itself
        return torch.optim.SGD(self.parameters(), lr=0.5)


def _fit(probe: _Probe, tmp_path) -> None:
    loader = DataLoader(TensorDataset(torch.rand(24, 3, 58, 58)), batch_size=8)
    trainer = L.Trainer(max_steps=3, val_check_interval=1, limit_val_batches=1,
                        accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False,
                        default_root_dir=tmp_path)
    trainer.fit(probe, loader, loader)


# Lightning warns of modules in eval mode at the start of training: here they are meant to be.
@pytest.mark.filterwarnings("ignore:Found .* module\\(s\\) in eval mode")
@pytest.mark.parametrize("train_mode", ["eval", "authors"])
def test_frozen_backbone_in_training(tmp_path, train_mode):
    torch.manual_seed(0)
    backbone = build_backbone(**SMALL, freeze=True, train_mode=train_mode)
    before = {k: v.clone() for k, v in backbone.state_dict().items()}
    probe = _Probe(backbone)
    head_before = probe.head.weight.detach().clone()

    _fit(probe, tmp_path)
    assert len(probe.seen["train"]) == 3
    if train_mode == "eval":  # eval mode throughout: deterministic features
        assert probe.seen["train"] == [({False}, True)] * 3
    else:  # train mode in training: stochastic depth makes two forwards differ
        assert probe.seen["train"] == [({True}, False)] * 3
    assert probe.seen["val"] and all(s == ({False}, True) for s in probe.seen["val"])
    after = backbone.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert all(p.grad is None and not p.requires_grad for p in backbone.parameters())
    assert not torch.equal(head_before, probe.head.weight)  # the step itself did happen


def test_frozen_eval_backbone_ignores_train():
    backbone = build_backbone(**SMALL, freeze=True, train_mode="eval")
    assert not backbone.training
    parent = nn.Sequential(backbone).train()
    assert parent.training and not any(m.training for m in backbone.modules())


def test_unfrozen_backbone_follows_train_and_eval():
    backbone = build_backbone(**SMALL, freeze=False, train_mode="eval")
    assert all(m.training for m in backbone.train().modules())
    assert not any(m.training for m in backbone.eval().modules())
    backbone.train()(torch.rand(2, 3, 58, 58)).sum().backward()
    assert all(p.requires_grad and p.grad is not None for p in backbone.parameters())


def test_forward_rejects_a_non_image_batch():
    backbone = build_backbone(**SMALL)
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\).*\(2, 4, 58, 58\)"):
        backbone(torch.rand(2, 4, 58, 58))


# --- factory and configs ------------------------------------------------------------------

@pytest.mark.parametrize(("kwargs", "key"), [
    (dict(name="convnext_huge"), "name:"),
    (dict(name="convnext_small", widths=[8], depths=[1]), "name:"),
    (dict(name="custom", widths=[8, 16]), "widths, depths:"),
    (dict(name="custom", widths=[8, 16], depths=[1]), "widths"),
    (dict(name="custom", widths=[8], depths=[1], pretrained=True), "pretrained:"),
    (dict(pretrained=True, weights="w.pth"), "pretrained, weights:"),
    (dict(train_mode="train"), "train_mode:"),
])
def test_factory_rejects_bad_settings(kwargs, key):
    with pytest.raises(ValueError) as err:
        build_backbone(**kwargs)
    assert str(err.value).startswith(key) and "\n" not in str(err.value)


def _compose(backbone: str, protocol: str):
    """The backbone settings as a training job builds them: the node train.py composes
    (presets inherit from convnext_small) under the protocol, which sets `train_mode`."""
    from hydra import compose, initialize_config_dir

    from cdr.method.protocol import ProtocolSpec

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"backbone={backbone}", f"protocol={protocol}"])
    return ProtocolSpec.from_dict(cfg.protocol).backbone(
        OmegaConf.to_container(cfg.backbone, resolve=True))


@pytest.mark.parametrize("backbone", ["convnext_tiny", "convnext_small", "convnext_base",
                                      "convnext_demo"])
def test_configs_hold_exactly_the_factory_arguments(backbone):
    settings = _compose(backbone, "authors")
    # every factory argument but `normalize`, which is the protocol's (CDRModule passes it)
    assert sorted(settings) == sorted(p for p in inspect.signature(build_backbone).parameters
                                      if p != "normalize")
    assert settings["train_mode"] == "authors"
    if backbone != "convnext_demo":
        assert settings | {"name": None} == {
            "name": None, "widths": None, "depths": None, "stochastic_depth_prob": None,
            "layer_scale": 1e-6, "pretrained": True, "weights": None, "freeze": True,
            "train_mode": "authors", "input_size": None, "taps": None}
        assert settings["name"] == backbone


def test_demo_config_builds_a_small_trainable_backbone():
    settings = _compose("convnext_demo", "clean")
    backbone = build_backbone(**settings)
    assert not settings["pretrained"] and not settings["freeze"]
    assert backbone.train().training
    assert backbone(torch.rand(2, 3, 58, 58)).shape == (2, backbone.out_dim)
    assert sum(p.numel() for p in backbone.parameters()) < 2_000_000
