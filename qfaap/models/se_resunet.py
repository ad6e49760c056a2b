"""SE-ResUNet (RA-L 2022, IEEE 9691835), as in models.md §7, without its dead ``conv6``.

A GR-ConvNet stem (9×9, then two 4×4 stride-2 convs) followed by a U-Net of
SE bottlenecks (no ×4 expansion) and ``Down``/``Up`` blocks. Two of the SE
bottlenecks (``seres2``, ``seres3``) are used twice, in the encoder and again
in the decoder (shared weights). Every skip is taken at the decoder input's
resolution, so ``Up`` upsamples both tensors. The reference's unused
transposed conv (82,976 parameters) is left out (SPEC §9). Widths are
hard-coded: only ``channel_size=32`` exists.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ._blocks import GraspHeads, SEBottleneck, conv_bn_act, xavier_init_convs
from ._registry import register_model
from .base import GraspModel


def double_conv(cin: int, cout: int, mid: int | None = None) -> nn.Sequential:
    """[conv3×3 (bias) → BN → ReLU] × 2."""
    mid = cout if mid is None else mid
    return nn.Sequential(conv_bn_act(cin, mid, 3, 1, 1), conv_bn_act(mid, cout, 3, 1, 1))


class Down(nn.Module):
    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = double_conv(cin, cout)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(F.max_pool2d(x, 2))


class Up(nn.Module):
    """Upsample decoder and skip ×2 (bilinear, align_corners), pad the decoder to the skip, concat [skip, x]."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = double_conv(cin, cout, cin // 2)

    def forward(self, x: Tensor, skip: Tensor) -> Tensor:
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        skip = F.interpolate(skip, scale_factor=2, mode="bilinear", align_corners=True)
        dy, dx = skip.shape[-2] - x.shape[-2], skip.shape[-1] - x.shape[-1]
        if dy or dx:
            x = F.pad(x, [dx // 2, dx - dx // 2, dy // 2, dy - dy // 2])
        return self.conv(torch.cat([skip, x], dim=1))


class SEResUNet(GraspModel):
    registry_name = "se_resunet"
    size_multiple = 4

    def __init__(self, in_channels: int = 3, channel_size: int = 32, dropout: float = 0.0,
                 input_size: int = 224):
        super().__init__(in_channels, input_size)
        if channel_size != 32:
            raise ValueError(f"se_resunet hard-codes its widths: channel_size must be 32, got {channel_size}")
        self.stem = conv_bn_act(in_channels, 32, 9, 1, 4)
        self.down0 = conv_bn_act(32, 64, 4, 2, 1)    # skip x0, 1/2
        self.down1 = conv_bn_act(64, 128, 4, 2, 1)   # skip x1, 1/4
        self.seres1 = SEBottleneck(64)
        self.seres2 = SEBottleneck(128)
        self.seres3 = SEBottleneck(256)
        self.seres4 = SEBottleneck(512)
        self.pool1 = Down(128, 256)                  # skip x2, 1/8
        self.pool2 = Down(256, 512)                  # skip x3, 1/16
        self.up1 = Up(1024, 256)
        self.up2 = Up(512, 128)
        self.up3 = Up(256, 64)
        self.up4 = Up(128, 32)
        self.heads = GraspHeads(32, kernel_size=3, padding=1, dropout=dropout)
        xavier_init_convs(self)

    def forward_features(self, x: Tensor) -> Tensor:
        x0 = self.down0(self.stem(x))
        x1 = self.down1(x0)
        x2 = self.pool1(self.seres2(x1))
        x3 = self.pool2(self.seres3(x2))
        x = self.seres4(x3)
        x = self.seres3(self.up1(x, x3))
        x = self.seres2(self.up2(x, x2))
        x = self.seres1(self.up3(x, x1))
        x = self.up4(x, x0)
        return self.heads(x)


@register_model
def se_resunet(in_channels: int = 3, **kwargs) -> SEResUNet:
    """SE-ResUNet: 16,318,692 parameters (rgb), 16,321,284 (rgbd); input 224."""
    return SEResUNet(in_channels, **kwargs)
