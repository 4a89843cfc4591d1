"""GPU paths against their CPU twins: run only where torch sees a CUDA device (`RunIf`)."""

from __future__ import annotations

import torch
from conftest import RunIf

from cdr.method.augment import augment_batch
from cdr.models.backbone import build_backbone


@RunIf(cuda=True)
def test_backbone_features_on_the_gpu_equal_the_cpu():
    torch.manual_seed(0)
    net = build_backbone("convnext_demo", widths=[24, 48, 96, 192], depths=[1, 1, 2, 1],
                         stochastic_depth_prob=0.0, pretrained=False, freeze=True,
                         train_mode="eval").eval()
    crops = torch.rand(8, 3, 58, 58)
    with torch.inference_mode():
        cpu = net(crops)
        gpu = net.cuda()(crops.cuda()).cpu()
    torch.testing.assert_close(gpu, cpu, atol=1e-4, rtol=1e-4)


@RunIf(cuda=True)
def test_augmentation_on_the_gpu_draws_reproducibly():
    crops = torch.randint(0, 256, (16, 3, 58, 58), dtype=torch.uint8).cuda()
    eligible = torch.arange(16) % 2 == 0
    draws = []
    for _ in range(2):
        generator = torch.Generator(device="cuda").manual_seed(7)
        draws.append(augment_batch(crops, eligible, generator))
    assert torch.equal(draws[0], draws[1])
    # ineligible rows are only converted to [0, 1]
    assert torch.equal(draws[0][1], crops[1].float() / 255)
