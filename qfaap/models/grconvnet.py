"""GR-ConvNet (Kumra et al., IROS 2020; skumra's ``grconvnet3``), as in models.md §5.

Stem conv 9×9 (c) → two 4×4 stride-2 convs (2c, 4c), five residual blocks at
1/4 resolution, two 4×4 transposed convs back up (the second with padding 2,
giving S+1), a 9×9 stride-1 transposed conv without activation, optional
per-head dropout and 2×2 heads that trim S+1 to S. BatchNorm + ReLU after each
of the first five convs.
"""

from __future__ import annotations

from torch import Tensor, nn

from ._blocks import GraspHeads, ResidualBlock, conv_bn_act, xavier_init_convs
from ._registry import register_model
from .base import GraspModel


class GRConvNet(GraspModel):
    registry_name = "grconvnet"
    size_multiple = 4

    def __init__(self, in_channels: int = 3, channel_size: int = 32, dropout: float = 0.0,
                 input_size: int = 224):
        super().__init__(in_channels, input_size)
        c = channel_size
        self.encoder = nn.Sequential(
            conv_bn_act(in_channels, c, 9, 1, 4),
            conv_bn_act(c, 2 * c, 4, 2, 1),
            conv_bn_act(2 * c, 4 * c, 4, 2, 1),
        )
        self.res = nn.Sequential(*(ResidualBlock(4 * c) for _ in range(5)))
        self.decoder = nn.Sequential(
            conv_bn_act(4 * c, 2 * c, 4, 2, 1, transpose=True, output_padding=1),
            conv_bn_act(2 * c, c, 4, 2, 2, transpose=True, output_padding=1),
            nn.ConvTranspose2d(c, c, 9, stride=1, padding=4),
        )
        self.heads = GraspHeads(c, kernel_size=2, dropout=dropout)
        xavier_init_convs(self)

    def forward_features(self, x: Tensor) -> Tensor:
        return self.heads(self.decoder(self.res(self.encoder(x))))


@register_model
def grconvnet(in_channels: int = 3, **kwargs) -> GRConvNet:
    """GR-ConvNet: 1,898,308 parameters (rgb), 1,900,900 (rgbd) at channel_size 32; input 224."""
    return GRConvNet(in_channels, **kwargs)
