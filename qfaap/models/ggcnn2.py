"""GG-CNN2 (Morrison et al., IJRR 2020), as in models.md §4.

Stride-1 convolutions with two 2×2 max-pools, two dilated 5×5 convs (dilation
2 and 4), bilinear ×2 upsampling (align_corners=True) and 1×1 heads; ReLU
after every conv but the heads, no normalisation. Widths c/2 (first four and
last two convs) and c (the dilated pair), c = ``channel_size`` = 32.
"""

from __future__ import annotations

from torch import Tensor, nn

from ._blocks import GraspHeads, xavier_init_convs
from ._registry import register_model
from .base import GraspModel


class GGCNN2(GraspModel):
    registry_name = "ggcnn2"
    size_multiple = 4  # two 2× pools then two 2× upsamplings

    def __init__(self, in_channels: int = 3, channel_size: int = 32, input_size: int = 300):
        super().__init__(in_channels, input_size)
        half, full = channel_size // 2, channel_size
        if half < 1:
            raise ValueError(f"ggcnn2 channel_size must be at least 2, got {channel_size}")

        def conv(cin: int, cout: int, k: int, dilation: int = 1) -> list[nn.Module]:
            return [nn.Conv2d(cin, cout, k, padding=dilation * (k // 2), dilation=dilation), nn.ReLU(inplace=True)]

        self.features = nn.Sequential(
            *conv(in_channels, half, 11), *conv(half, half, 5),
            nn.MaxPool2d(2, 2),
            *conv(half, half, 5), *conv(half, half, 5),
            nn.MaxPool2d(2, 2),
            *conv(half, full, 5, dilation=2), *conv(full, full, 5, dilation=4),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
            *conv(full, half, 3),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
            *conv(half, half, 3),
        )
        self.heads = GraspHeads(half, kernel_size=1)
        xavier_init_convs(self)

    def forward_features(self, x: Tensor) -> Tensor:
        return self.heads(self.features(x))


@register_model
def ggcnn2(in_channels: int = 3, **kwargs) -> GGCNN2:
    """GG-CNN2: 70,548 parameters (rgb), 72,484 (rgbd); input 300 (multiples of 4)."""
    return GGCNN2(in_channels, **kwargs)
