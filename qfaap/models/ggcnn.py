"""GG-CNN (Morrison et al., RSS 2018), as in models.md §3.

Plain encoder–decoder, 300×300 input, no normalisation layers, no skips.
Widths c, c/2, c/4, c/4, c/2, c (c = ``channel_size``, 32 by default),
kernels 9/5/3, strides 3/2/2, transposed convs back up, 2×2 heads that trim
the 301-pixel last feature map to 300. The output equals the input size only
for multiples of 12, so other sizes are refused with that message.
"""

from __future__ import annotations

from torch import Tensor, nn

from ._blocks import GraspHeads, xavier_init_convs
from ._registry import register_model
from .base import GraspModel


class GGCNN(GraspModel):
    registry_name = "ggcnn"
    size_multiple = 12

    def __init__(self, in_channels: int = 3, channel_size: int = 32, input_size: int = 300):
        super().__init__(in_channels, input_size)
        c1, c2, c3 = channel_size, channel_size // 2, channel_size // 4
        if c3 < 1:
            raise ValueError(f"ggcnn channel_size must be at least 4, got {channel_size}")
        relu = lambda: nn.ReLU(inplace=True)  # noqa: E731
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, c1, 9, stride=3, padding=3), relu(),
            nn.Conv2d(c1, c2, 5, stride=2, padding=2), relu(),
            nn.Conv2d(c2, c3, 3, stride=2, padding=1), relu(),
            nn.ConvTranspose2d(c3, c3, 3, stride=2, padding=1, output_padding=1), relu(),
            nn.ConvTranspose2d(c3, c2, 5, stride=2, padding=2, output_padding=1), relu(),
            nn.ConvTranspose2d(c2, c1, 9, stride=3, padding=3, output_padding=1), relu(),
        )
        self.heads = GraspHeads(c1, kernel_size=2)
        xavier_init_convs(self)

    def forward_features(self, x: Tensor) -> Tensor:
        return self.heads(self.features(x))


@register_model
def ggcnn(in_channels: int = 3, **kwargs) -> GGCNN:
    """GG-CNN: 67,604 parameters (rgb), 70,196 (rgbd); input 300 (multiples of 12)."""
    return GGCNN(in_channels, **kwargs)
