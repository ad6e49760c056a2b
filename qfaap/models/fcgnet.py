"""FCG-Net ("CPS-ResNet", ICICML 2022), as in models.md §6, without its dead layers.

GR-ConvNet with Mish activations, one YOLOv4-tiny-style CSP block
(``resbody``) applied five times in a row with shared weights, a long residual
around residual blocks 2–5, and two FPN-like upsampling side branches added
into the decoder. The reference's unused ``res0`` and ``up3`` modules (239,424
parameters that never receive a gradient) are left out (SPEC §9). The CSP
block and the decoder hard-code 128/64/32 channels, so only
``channel_size=32`` exists.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ._blocks import GraspHeads, ResidualBlock, conv_bn_act, xavier_init_convs
from ._registry import register_model
from .base import GraspModel


def basic_conv(cin: int, cout: int, k: int) -> nn.Sequential:
    """Conv(k, 'same', no bias) → BN → Mish."""
    return conv_bn_act(cin, cout, k, 1, k // 2, bias=False, act=nn.Mish(inplace=True))


class CSPBlock(nn.Module):
    """The CSP block ("Resblock_body"): in → 2·out channels at unchanged resolution.

    a = conv3(in→out); b = conv3 on the second half of a's channels; c = conv3(b);
    d = conv1(concat[c, b]); output concat[a, d].
    """

    def __init__(self, cin: int, cout: int):
        super().__init__()
        half = cout // 2
        self.conv_a = basic_conv(cin, cout, 3)
        self.conv_b = basic_conv(half, half, 3)
        self.conv_c = basic_conv(half, half, 3)
        self.conv_d = basic_conv(cout, cout, 1)

    def forward(self, x: Tensor) -> Tensor:
        a = self.conv_a(x)
        b = self.conv_b(a[:, a.shape[1] // 2:])
        c = self.conv_c(b)
        d = self.conv_d(torch.cat([c, b], dim=1))
        return torch.cat([a, d], dim=1)


class SideUpsample(nn.Module):
    """Conv1×1 (no bias) → BN → LeakyReLU(0.1) → nearest ×2."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = conv_bn_act(cin, cout, 1, bias=False, act=nn.LeakyReLU(0.1, inplace=True))

    def forward(self, x: Tensor) -> Tensor:
        return F.interpolate(self.conv(x), scale_factor=2, mode="nearest")


class FCGNet(GraspModel):
    registry_name = "fcgnet"
    size_multiple = 4
    csp_repeats = 5

    def __init__(self, in_channels: int = 3, channel_size: int = 32, dropout: float = 0.0,
                 input_size: int = 224):
        super().__init__(in_channels, input_size)
        if channel_size != 32:
            raise ValueError(f"fcgnet hard-codes its widths: channel_size must be 32, got {channel_size}")
        mish = lambda: nn.Mish(inplace=True)  # noqa: E731
        self.encoder = nn.Sequential(
            conv_bn_act(in_channels, 32, 9, 1, 4, act=mish()),
            conv_bn_act(32, 64, 4, 2, 1, act=mish()),
            conv_bn_act(64, 128, 4, 2, 1, act=mish()),
        )
        self.resbody = CSPBlock(128, 64)  # applied csp_repeats times, shared weights
        self.res1 = ResidualBlock(128)
        self.res = nn.Sequential(*(ResidualBlock(128) for _ in range(4)))
        self.side1 = SideUpsample(128, 64)
        self.up1 = conv_bn_act(128, 64, 3, 2, 1, transpose=True, output_padding=1, act=mish())
        self.side2 = nn.Sequential(SideUpsample(64, 32), nn.Conv2d(32, 32, 2, padding=1))
        self.up2 = nn.Sequential(
            conv_bn_act(64, 32, 4, 2, 1, transpose=True, output_padding=1, act=mish()),
            nn.ConvTranspose2d(32, 32, 9, stride=1, padding=4),
        )
        self.heads = GraspHeads(32, kernel_size=2, dropout=dropout)
        xavier_init_convs(self)

    def forward_features(self, x: Tensor) -> Tensor:
        x = self.encoder(x)
        for _ in range(self.csp_repeats):
            x = self.resbody(x)
        route = self.res1(x)
        x = self.res(route) + route
        x = self.up1(x) + self.side1(x)
        x = self.up2(x) + self.side2(x)
        return self.heads(x)


@register_model
def fcgnet(in_channels: int = 3, **kwargs) -> FCGNet:
    """FCG-Net: 1,952,164 parameters (rgb), 1,954,756 (rgbd); input 224."""
    return FCGNet(in_channels, **kwargs)
