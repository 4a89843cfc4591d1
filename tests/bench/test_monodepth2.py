"""The network of Monodepth2's architecture (against the published model's facts) and the
speed benchmark's pipelines."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from cdr.bench.monodepth2 import DepthDecoder, Monodepth2, ResnetEncoder
from cdr.bench.speed import BASE, Monodepth2EndToEnd, effects, measure
from cdr.models.backbone import build_backbone
from cdr.models.cdr import CDRNet


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_sizes_are_monodepth2s():
    model = Monodepth2()
    # torchvision's ResNet-18 has 11 689 512 parameters, 513 000 of them in its classifier
    assert n_params(model.encoder) == 11_689_512 - 513_000
    # Monodepth2 with the ResNet-18 encoder: 14.3 M parameters in all
    assert n_params(model) == 14_329_236


def test_state_dict_names_and_shapes_follow_monodepth2s_files():
    encoder, decoder = ResnetEncoder().state_dict(), DepthDecoder().state_dict()
    assert encoder["encoder.conv1.weight"].shape == (64, 3, 7, 7)
    assert encoder["encoder.layer2.0.downsample.0.weight"].shape == (128, 64, 1, 1)
    assert encoder["encoder.layer4.1.bn2.running_var"].shape == (512,)
    # depth.pth: per level 4 … 0 two ConvBlocks, then the disparity heads of scales 0-3
    assert decoder["decoder.0.conv.conv.weight"].shape == (256, 512, 3, 3)
    assert decoder["decoder.1.conv.conv.weight"].shape == (256, 512, 3, 3)  # 256 + skip 256
    assert decoder["decoder.7.conv.conv.weight"].shape == (32, 96, 3, 3)  # 32 + skip 64
    assert decoder["decoder.9.conv.conv.weight"].shape == (16, 16, 3, 3)  # no skip at level 0
    assert decoder["decoder.10.conv.weight"].shape == (1, 16, 3, 3)
    assert decoder["decoder.13.conv.weight"].shape == (1, 128, 3, 3)
    assert len(decoder) == 2 * 14


def test_feature_maps_and_disparity_at_the_kitti_input_size():
    model = Monodepth2().eval()
    x = torch.rand(1, 3, 320, 1024)
    with torch.no_grad():
        features = model.encoder(x)
        disp = model.decoder(features, scales=(0, 1, 2, 3))
        sigma = model(x)
    assert [tuple(f.shape[1:]) for f in features] == [
        (64, 160, 512), (64, 80, 256), (128, 40, 128), (256, 20, 64), (512, 10, 32)]
    assert {s: tuple(d.shape) for s, d in disp.items()} == {
        0: (1, 1, 320, 1024), 1: (1, 1, 160, 512), 2: (1, 1, 80, 256), 3: (1, 1, 40, 128)}
    torch.testing.assert_close(sigma, disp[0])
    assert 0 < sigma.min() and sigma.max() < 1
    with pytest.raises(ValueError, match="multiples of 32"):
        model(torch.rand(1, 3, 375, 1242))


class ConstantDisparity(torch.nn.Module):
    def __init__(self, sigma: float):
        super().__init__()
        self.sigma = sigma

    def forward(self, x):
        return torch.full((x.shape[0], 1, *x.shape[-2:]), self.sigma)


def test_monodepth2_end_to_end_applies_eq1_and_the_box_average():
    frames = torch.randint(0, 256, (2, 3, 375, 1242), dtype=torch.uint8)
    boxes = torch.tensor([[10, 20, 60, 90], [500, 100, 700, 300], [0, 0, 1242, 375]])
    index = torch.tensor([0, 1, 1])
    focal = torch.full((3,), 721.5)
    # σ = 0.5: s = 1/100 + (1/0.1 - 1/100) · 0.5 = 5.005, D = 5.4 / s
    half = Monodepth2EndToEnd(ConstantDisparity(0.5), channels_last=False, compiled=False)
    assert half(frames, boxes, index, focal, focal) == pytest.approx([5.4 / 5.005] * 3, rel=1e-6)
    # σ = 0: D = 540 m, capped at 80 m by the box average
    zero = Monodepth2EndToEnd(ConstantDisparity(0.0), channels_last=False, compiled=False)
    assert zero(frames, boxes, index, focal, focal) == pytest.approx([80.0] * 3)


def test_benchmark_reports_every_figure_on_small_models():
    net = CDRNet(build_backbone("tiny", widths=[8, 16, 32, 64], depths=[1, 1, 1, 1],
                                freeze=False)).eval()
    settings = [BASE, replace(BASE, channels_last=False), replace(BASE, grad_mode="no_grad")]
    results = measure(net, Monodepth2().eval(), settings, torch.device("cpu"),
                      box_counts=(1, 2), frames_per_call=(1, 2), repeats=1, warmup=0,
                      frame_size=(248, 75), md2_size=(128, 64))
    assert [r["name"] for r in results] == [
        "fp32 channels_last inference_mode", "fp32 contiguous inference_mode",
        "fp32 channels_last no_grad"]
    for result in results:
        assert set(result["end_to_end"]) == set(result["networks"]) == {1, 2}
        for figures in (*result["end_to_end"].values(), *result["networks"].values()):
            assert figures["cdr_fps"] > 0 and figures["monodepth2_fps"] > 0
            assert figures["ratio"] == pytest.approx(figures["cdr_fps"]
                                                     / figures["monodepth2_fps"])
        assert set(result["objects_per_s"]) == {1, 2}
    base = results[0]
    other = {**base, "name": "other", "end_to_end": {
        n: {**v, "cdr_fps": 2 * v["cdr_fps"]} for n, v in base["end_to_end"].items()}}
    assert effects([base, other])["other"][1] == {"cdr": 2.0, "monodepth2": 1.0}
