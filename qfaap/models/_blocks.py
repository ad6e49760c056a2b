"""Building blocks shared by several networks of the zoo (each defined once)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class GraspHeads(nn.Module):
    """The four output heads (quality, cos, sin, width) as one convolution.

    The reference has four ``Conv2d(C→1)`` heads; one ``Conv2d(C→4)`` holds the
    same weights (4·(C·k²+1) parameters) and runs as one op. Per-head dropout
    (the reference applies a separate ``Dropout`` before each head) becomes a
    grouped convolution over four independently dropped copies of the feature
    map, with the same weight tensor, so train and eval use one set of weights.
    """

    def __init__(self, in_channels: int, kernel_size: int = 1, padding: int = 0,
                 bias: bool = True, dropout: float = 0.0):
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.conv = nn.Conv2d(in_channels, 4, kernel_size, padding=padding, bias=bias)
        self.dropout = float(dropout)

    def forward(self, x: Tensor) -> Tensor:
        if self.training and self.dropout > 0:
            drops = torch.cat([F.dropout(x, self.dropout, True) for _ in range(4)], dim=1)
            return F.conv2d(drops, self.conv.weight, self.conv.bias, padding=self.conv.padding, groups=4)
        return self.conv(x)

    def extra_repr(self) -> str:
        return f"dropout={self.dropout}"


def xavier_init_convs(module: nn.Module) -> None:
    """Xavier-uniform (gain 1) on every Conv2d/ConvTranspose2d weight, as the reference CNNs.

    The combined head conv is initialised per output channel, so each head gets
    the bound that a separate C→1 conv would have.
    """
    head_convs = {id(m.conv) for m in module.modules() if isinstance(m, GraspHeads)}
    for m in module.modules():
        if isinstance(m, GraspHeads):
            for i in range(m.conv.weight.shape[0]):
                nn.init.xavier_uniform_(m.conv.weight.data[i:i + 1])
        elif isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)) and id(m) not in head_convs:
            nn.init.xavier_uniform_(m.weight)


def conv_bn_act(cin: int, cout: int, kernel: int, stride: int = 1, padding: int = 0, *,
                bias: bool = True, act: nn.Module | None = None, transpose: bool = False,
                output_padding: int = 0) -> nn.Sequential:
    """Conv (or transposed conv) → BatchNorm → activation (ReLU unless given)."""
    if transpose:
        conv: nn.Module = nn.ConvTranspose2d(cin, cout, kernel, stride, padding,
                                             output_padding=output_padding, bias=bias)
    else:
        conv = nn.Conv2d(cin, cout, kernel, stride, padding, bias=bias)
    return nn.Sequential(conv, nn.BatchNorm2d(cout), act if act is not None else nn.ReLU(inplace=True))


class ResidualBlock(nn.Module):
    """GR-ConvNet's residual block: conv3×3 → BN → ReLU → conv3×3 → BN, + identity.

    No activation after the addition (as the reference). Used by GR-ConvNet and FCG-Net.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        return x + self.bn2(self.conv2(y))


class SELayer(nn.Module):
    """Squeeze-and-excitation: global average pool → FC(c→c/r) → ReLU → FC(c/r→c) → sigmoid → rescale."""

    def __init__(self, channels: int, reduction: int = 16):
        super().__init__()
        hidden = channels // reduction
        self.fc1 = nn.Linear(channels, hidden, bias=False)
        self.fc2 = nn.Linear(hidden, channels, bias=False)

    def forward(self, x: Tensor) -> Tensor:
        w = x.mean(dim=(2, 3))
        w = torch.sigmoid(self.fc2(F.relu(self.fc1(w), inplace=True)))
        return x * w[:, :, None, None]


class SEBottleneck(nn.Module):
    """SE bottleneck without the ×4 expansion (SE-ResUNet's variant), stride 1, identity shortcut.

    1×1 → BN → ReLU → 3×3 → BN → ReLU → 1×1 → BN → SE, + identity, ReLU.
    """

    def __init__(self, channels: int, reduction: int = 16):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.conv3 = nn.Conv2d(channels, channels, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(channels)
        self.se = SELayer(channels, reduction)

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = F.relu(self.bn2(self.conv2(y)), inplace=True)
        y = self.se(self.bn3(self.conv3(y)))
        return F.relu(x + y, inplace=True)
