"""A network of Monodepth2's architecture (Godard et al., ICCV 2019): ResNet-18 encoder and the
depth decoder with skip connections, for the response-speed comparison (the paper's §3.3; docs/method.md §21) and
the dense baseline of "Data preparation", step 3.

Written for this project from the published architecture, without torchvision. Module names
follow Monodepth2's (`encoder.encoder.layer1.0.conv1`, `decoder.decoder.<k>.conv.conv`), so
its `encoder.pth` / `depth.pth` state dicts would load by name; here the weights are random.

- Encoder: torchvision's ResNet-18 trunk (conv1 7×7/2, BN, ReLU, 3×3/2 max pool, layer1-4 of
  two BasicBlocks each, 64/128/256/512 channels) on (x − 0.45) / 0.225; the five feature
  maps after the first ReLU and after each layer are the decoder's input (1/2 … 1/32).
- Decoder: channels (16, 32, 64, 128, 256); at level i = 4 … 0 a ConvBlock, ×2 nearest
  upsampling, concatenation with encoder feature i − 1 (i > 0), a second ConvBlock; a
  ConvBlock is a reflection-padded 3×3 conv and ELU. Sigmoid disparity heads (reflection-padded
  3×3 conv to one channel) at scales 0-3; at inference only scale 0, the input's size, is used.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

#: ResNet-18: BasicBlocks per layer and their widths
RESNET18_BLOCKS = (2, 2, 2, 2)
RESNET18_WIDTHS = (64, 128, 256, 512)
#: channels of the five encoder feature maps (after conv1's ReLU, then layer1 … layer4)
ENCODER_CHANNELS = (64, 64, 128, 256, 512)
DECODER_CHANNELS = (16, 32, 64, 128, 256)
DISP_SCALES = (0, 1, 2, 3)
#: Monodepth2's fixed input normalisation (one mean and std for all channels)
INPUT_MEAN, INPUT_STD = 0.45, 0.225
#: the KITTI input size of the mono+stereo model the paper compares with (width, height)
INPUT_SIZE = (1024, 320)


class BasicBlock(nn.Module):
    """Two 3×3 conv + BN, a residual connection (1×1 conv + BN where the shape changes)."""

    def __init__(self, in_channels: int, channels: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(channels, channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.downsample = None
        if stride != 1 or in_channels != channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, channels, 1, stride, bias=False), nn.BatchNorm2d(channels))

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + identity)


class ResNet18Trunk(nn.Module):
    """torchvision's ResNet-18 without its pooling and classifier, names as torchvision's."""

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        in_channels = 64
        for n, (blocks, width) in enumerate(zip(RESNET18_BLOCKS, RESNET18_WIDTHS), start=1):
            stride = 1 if n == 1 else 2
            layer = [BasicBlock(in_channels, width, stride)]
            layer += [BasicBlock(width, width) for _ in range(blocks - 1)]
            self.add_module(f"layer{n}", nn.Sequential(*layer))
            in_channels = width
        # torchvision's initialisation
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)


class ResnetEncoder(nn.Module):
    """(B, 3, H, W) image in [0, 1] -> five feature maps at 1/2, 1/4, 1/8, 1/16, 1/32."""

    num_ch_enc = ENCODER_CHANNELS

    def __init__(self):
        super().__init__()
        self.encoder = ResNet18Trunk()

    def forward(self, image: Tensor) -> list[Tensor]:
        net = self.encoder
        x = net.relu(net.bn1(net.conv1((image - INPUT_MEAN) / INPUT_STD)))
        features = [x]
        x = net.layer1(net.maxpool(x))
        features.append(x)
        for layer in (net.layer2, net.layer3, net.layer4):
            x = layer(x)
            features.append(x)
        return features


class Conv3x3(nn.Module):
    """Reflection padding by one pixel, then a 3×3 convolution (with bias)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(in_channels, out_channels, 3)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    """Conv3x3 and ELU."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    """Five encoder feature maps -> sigmoid disparities {scale: (B, 1, H / 2^scale, W / 2^scale)}.

    `decoder` lists the layers in Monodepth2's order (per level 4 … 0 its two ConvBlocks, then
    the disparity heads of scales 0-3), so the state dict's keys are Monodepth2's."""

    def __init__(self, num_ch_enc: Sequence[int] = ENCODER_CHANNELS,
                 scales: Sequence[int] = DISP_SCALES):
        super().__init__()
        self.scales = tuple(scales)
        ch = DECODER_CHANNELS
        layers: list[nn.Module] = []
        for i in range(4, -1, -1):
            layers.append(ConvBlock(num_ch_enc[-1] if i == 4 else ch[i + 1], ch[i]))
            layers.append(ConvBlock(ch[i] + (num_ch_enc[i - 1] if i > 0 else 0), ch[i]))
        layers += [Conv3x3(ch[s], 1) for s in self.scales]
        self.decoder = nn.ModuleList(layers)

    def upconv(self, level: int, k: int) -> ConvBlock:
        """ConvBlock k (0: before, 1: after the upsampling) of level 4 … 0."""
        return self.decoder[2 * (4 - level) + k]

    def dispconv(self, scale: int) -> Conv3x3:
        return self.decoder[10 + self.scales.index(scale)]

    def forward(self, features: Sequence[Tensor], scales: Iterable[int] = (0,)
                ) -> dict[int, Tensor]:
        wanted = set(scales)
        unknown = wanted - set(self.scales)
        if unknown:
            raise ValueError(f"scales {sorted(unknown)}: this decoder has {list(self.scales)}")
        outputs = {}
        x = features[-1]
        for i in range(4, -1, -1):
            x = F.interpolate(self.upconv(i, 0)(x), scale_factor=2, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], 1)
            x = self.upconv(i, 1)(x)
            if i in wanted:
                outputs[i] = torch.sigmoid(self.dispconv(i)(x))
        return outputs


class Monodepth2(nn.Module):
    """Encoder and decoder: (B, 3, H, W) image in [0, 1] (H, W multiples of 32) -> the sigmoid
    disparity σ at the input's size, (B, 1, H, W)."""

    def __init__(self):
        super().__init__()
        self.encoder = ResnetEncoder()
        self.decoder = DepthDecoder(self.encoder.num_ch_enc)

    def forward(self, image: Tensor) -> Tensor:
        if image.shape[-1] % 32 or image.shape[-2] % 32:
            raise ValueError(f"Monodepth2 input: height and width must be multiples of 32, got "
                             f"{tuple(image.shape[-2:])}")
        return self.decoder(self.encoder(image), scales=(0,))[0]
