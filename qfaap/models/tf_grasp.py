"""TF-Grasp (Wang, Zhou & Kan, RA-L 2022): a Swin-Unet encoder–decoder, as in models.md §8.

4×4 patch embedding, four Swin stages (2 blocks each; W-MSA then SW-MSA,
7×7 windows, relative position bias, ReLU MLPs), patch merging down to 1/32,
a mirrored decoder with skip concatenations, and a final ×4 patch expansion
to full resolution followed by 1×1 heads without bias. Built as the authors
train it: ``embed_dim=48, num_heads=(1, 2, 4, 8)``.

Departures from the reference (SPEC §9):

* Patch expanding is a true spatial expansion: each token's 2×2 (or 4×4)
  block of sub-pixels is placed at its own location, as Swin-Unet intends. The
  reference reshapes (B, H, W, C) to (B, 2H, 2W, C/4) directly, which lays
  a token's sub-pixels out along a row that wraps, so its decoder joins
  encoder and decoder features from different places.
* Any input side that is a multiple of 32 works (the reference asserts 224):
  maps that are not a multiple of the window are padded and the padded keys
  masked; a map no larger than the window uses one unshifted window, as the
  reference does for its 7×7 bottleneck. At 224 the computation is the
  reference's (no padding occurs).
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ._blocks import GraspHeads
from ._registry import register_model
from .base import GraspModel

_MASK_VALUE = -100.0  # as Swin: large enough to zero a softmax entry, finite to avoid NaN rows


class DropPath(nn.Module):
    """Stochastic depth: drop the whole residual branch per sample while training."""

    def __init__(self, p: float = 0.0):
        super().__init__()
        self.p = float(p)

    def forward(self, x: Tensor) -> Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty((x.shape[0],) + (1,) * (x.dim() - 1)).bernoulli_(keep)
        return x * mask / keep

    def extra_repr(self) -> str:
        return f"p={self.p}"


def window_partition(x: Tensor, ws: int) -> Tensor:
    """(B, H, W, C) → (B, nW, ws·ws, C)."""
    b, h, w, c = x.shape
    x = x.reshape(b, h // ws, ws, w // ws, ws, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(b, (h // ws) * (w // ws), ws * ws, c)


def window_reverse(windows: Tensor, ws: int, h: int, w: int) -> Tensor:
    """(B, nW, ws·ws, C) → (B, H, W, C)."""
    b, _, _, c = windows.shape
    x = windows.reshape(b, h // ws, w // ws, ws, ws, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(b, h, w, c)


def _relative_position_index(ws: int) -> Tensor:
    coords = torch.stack(torch.meshgrid(torch.arange(ws), torch.arange(ws), indexing="ij")).flatten(1)
    rel = (coords[:, :, None] - coords[:, None, :]).permute(1, 2, 0) + (ws - 1)
    return rel[..., 0] * (2 * ws - 1) + rel[..., 1]


class WindowAttention(nn.Module):
    """Multi-head self-attention inside windows with a learned relative position bias."""

    def __init__(self, dim: int, window_size: int, num_heads: int, qkv_bias: bool = True,
                 qk_scale: float | None = None):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.window_size = window_size
        self.scale = qk_scale
        self.relative_position_bias_table = nn.Parameter(torch.zeros((2 * window_size - 1) ** 2, num_heads))
        self.register_buffer("relative_position_index", _relative_position_index(window_size), persistent=False)
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        nn.init.trunc_normal_(self.relative_position_bias_table, std=0.02)

    def position_bias(self) -> Tensor:
        n = self.window_size ** 2
        bias = self.relative_position_bias_table[self.relative_position_index.reshape(-1)]
        return bias.reshape(n, n, self.num_heads).permute(2, 0, 1)  # heads, N, N

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        """x: (B, nW, N, C); mask: (nW, N, N) additive or None."""
        b, nw, n, c = x.shape
        qkv = self.qkv(x).reshape(b, nw, n, 3, self.num_heads, c // self.num_heads)
        q, k, v = qkv.permute(3, 0, 1, 4, 2, 5).unbind(0)  # each B, nW, heads, N, d
        bias = self.position_bias().to(q.dtype)
        if mask is not None:
            bias = bias + mask[:, None].to(q.dtype)  # nW, heads, N, N
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=bias, scale=self.scale)
        return self.proj(out.transpose(2, 3).reshape(b, nw, n, c))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.ReLU(inplace=True)  # the reference's default (Swin itself uses GELU)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class SwinBlock(nn.Module):
    def __init__(self, dim: int, num_heads: int, window_size: int = 7, shifted: bool = False,
                 mlp_ratio: float = 4.0, qkv_bias: bool = True, qk_scale: float | None = None,
                 drop_path: float = 0.0):
        super().__init__()
        self.window_size = window_size
        self.shifted = shifted
        self.norm1 = nn.LayerNorm(dim)
        self.attn = WindowAttention(dim, window_size, num_heads, qkv_bias, qk_scale)
        self.drop_path = DropPath(drop_path)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self._masks: dict[tuple, Tensor | None] = {}

    def _shift(self, h: int, w: int) -> int:
        return self.window_size // 2 if self.shifted and min(h, w) > self.window_size else 0

    def _mask(self, h: int, w: int, device: torch.device) -> Tensor | None:
        """Additive (nW, N, N) mask for shifted windows and padded keys; cached per size and device."""
        key = (h, w, str(device))
        if key not in self._masks:
            ws, shift = self.window_size, self._shift(h, w)
            hp, wp = -(-h // ws) * ws, -(-w // ws) * ws
            if shift == 0 and (hp, wp) == (h, w):
                self._masks[key] = None
            else:
                region = torch.zeros(hp, wp)
                if shift:
                    cuts = (slice(0, -ws), slice(-ws, -shift), slice(-shift, None))
                    for i, hs in enumerate(cuts):
                        for j, wsl in enumerate(cuts):
                            region[hs, wsl] = 3 * i + j
                padded = torch.zeros(hp, wp)
                padded[h:, :] = 1
                padded[:, w:] = 1
                padded = torch.roll(padded, (-shift, -shift), dims=(0, 1))
                reg = window_partition(region[None, :, :, None], ws)[0, :, :, 0]   # nW, N
                pad = window_partition(padded[None, :, :, None], ws)[0, :, :, 0]
                mask = (reg[:, :, None] != reg[:, None, :]) | (pad[:, None, :] > 0)
                self._masks[key] = (mask.float() * _MASK_VALUE).to(device)
        return self._masks[key]

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        b, length, c = x.shape
        ws, shift = self.window_size, self._shift(h, w)
        y = self.norm1(x).reshape(b, h, w, c)
        hp, wp = -(-h // ws) * ws, -(-w // ws) * ws
        if (hp, wp) != (h, w):
            y = F.pad(y, (0, 0, 0, wp - w, 0, hp - h))
        if shift:
            y = torch.roll(y, (-shift, -shift), dims=(1, 2))
        y = window_reverse(self.attn(window_partition(y, ws), self._mask(h, w, x.device)), ws, hp, wp)
        if shift:
            y = torch.roll(y, (shift, shift), dims=(1, 2))
        y = y[:, :h, :w].reshape(b, length, c)
        x = x + self.drop_path(y)
        return x + self.drop_path(self.mlp(self.norm2(x)))


class PatchMerging(nn.Module):
    """2×2 neighbourhood → channels (4C), LayerNorm, Linear 4C→2C: half resolution, double width."""

    def __init__(self, dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(4 * dim)
        self.reduction = nn.Linear(4 * dim, 2 * dim, bias=False)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        b, _, c = x.shape
        x = x.reshape(b, h, w, c)
        x = torch.cat([x[:, 0::2, 0::2], x[:, 1::2, 0::2], x[:, 0::2, 1::2], x[:, 1::2, 1::2]], dim=-1)
        return self.reduction(self.norm(x.reshape(b, (h // 2) * (w // 2), 4 * c)))


class PatchExpand(nn.Module):
    """Linear C→f²·C/f' then a spatial f×f expansion: each token becomes its own f×f block of pixels.

    ``factor=2`` halves the width (Swin-Unet's PatchExpand); ``factor=4`` keeps it
    (the final ×4 expansion).
    """

    def __init__(self, dim: int, factor: int = 2):
        super().__init__()
        self.factor = factor
        self.out_dim = dim // 2 if factor == 2 else dim
        self.expand = nn.Linear(dim, factor * factor * self.out_dim, bias=False)
        self.norm = nn.LayerNorm(self.out_dim)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        b = x.shape[0]
        f, c = self.factor, self.out_dim
        x = self.expand(x).reshape(b, h, w, f, f, c).permute(0, 1, 3, 2, 4, 5)
        return self.norm(x.reshape(b, h * f * w * f, c))


class SwinStage(nn.Module):
    def __init__(self, dim: int, depth: int, num_heads: int, window_size: int, drop_path: Sequence[float],
                 mlp_ratio: float, qkv_bias: bool, qk_scale: float | None):
        super().__init__()
        self.blocks = nn.ModuleList(
            SwinBlock(dim, num_heads, window_size, shifted=i % 2 == 1, mlp_ratio=mlp_ratio,
                      qkv_bias=qkv_bias, qk_scale=qk_scale, drop_path=drop_path[i])
            for i in range(depth)
        )

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        for blk in self.blocks:
            x = blk(x, h, w)
        return x


class TFGrasp(GraspModel):
    registry_name = "tf_grasp"
    size_multiple = 32  # 4×4 patches, then three 2× merges

    def __init__(self, in_channels: int = 3, embed_dim: int = 48, depths: Sequence[int] = (2, 2, 2, 2),
                 num_heads: Sequence[int] = (1, 2, 4, 8), window_size: int = 7, mlp_ratio: float = 4.0,
                 qkv_bias: bool = True, qk_scale: float | None = None, drop_path_rate: float = 0.1,
                 input_size: int = 224):
        super().__init__(in_channels, input_size)
        depths, num_heads = tuple(depths), tuple(num_heads)
        if len(depths) != 4 or len(num_heads) != 4:
            raise ValueError("tf_grasp needs four stages: depths and num_heads of length 4")
        e = embed_dim
        self.patch_embed = nn.Conv2d(in_channels, e, 4, stride=4)
        self.patch_norm = nn.LayerNorm(e)
        dpr = torch.linspace(0, drop_path_rate, sum(depths)).tolist()
        starts = [sum(depths[:i]) for i in range(4)]

        def stage(i: int) -> SwinStage:
            return SwinStage(e * 2 ** i, depths[i], num_heads[i], window_size,
                             dpr[starts[i]:starts[i] + depths[i]], mlp_ratio, qkv_bias, qk_scale)

        self.encoder = nn.ModuleList(stage(i) for i in range(4))
        self.merges = nn.ModuleList(PatchMerging(e * 2 ** i) for i in range(3))
        self.norm = nn.LayerNorm(e * 8)
        # decoder level j = 1, 2, 3 works at the resolution and width of encoder stage 3 - j
        self.expands = nn.ModuleList(PatchExpand(e * 2 ** (3 - j)) for j in range(3))  # 8e→4e, 4e→2e, 2e→e
        self.concat_back = nn.ModuleList(nn.Linear(2 * e * 2 ** (3 - j), e * 2 ** (3 - j)) for j in (1, 2, 3))
        self.decoder = nn.ModuleList(stage(3 - j) for j in (1, 2, 3))
        self.norm_up = nn.LayerNorm(e)
        self.final_expand = PatchExpand(e, factor=4)
        self.heads = GraspHeads(e, kernel_size=1, bias=False)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward_features(self, x: Tensor) -> Tensor:
        b = x.shape[0]
        x = self.patch_embed(x)
        h, w = x.shape[-2:]
        x = self.patch_norm(x.flatten(2).transpose(1, 2))
        skips = []
        for i, stg in enumerate(self.encoder):
            skips.append(x)
            x = stg(x, h, w)
            if i < 3:
                x = self.merges[i](x, h, w)
                h, w = h // 2, w // 2
        x = self.norm(x)
        for j in range(3):
            x = self.expands[j](x, h, w)
            h, w = 2 * h, 2 * w
            x = self.concat_back[j](torch.cat([x, skips[2 - j]], dim=-1))
            x = self.decoder[j](x, h, w)
        x = self.final_expand(self.norm_up(x), h, w)
        x = x.transpose(1, 2).reshape(b, -1, 4 * h, 4 * w)
        return self.heads(x)


@register_model
def tf_grasp(in_channels: int = 3, **kwargs) -> TFGrasp:
    """TF-Grasp (embed 48, heads 1/2/4/8): 6,811,340 parameters (rgb), 6,812,108 (rgbd); input 224."""
    return TFGrasp(in_channels, **kwargs)
