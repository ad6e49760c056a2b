"""Registry-wide tests: parameter counts (models.md, exercised counts), shapes, gradients, sizes."""

import pytest
import torch

from qfaap.models import create_model, list_models

ALL = ["fcgnet", "ggcnn", "ggcnn2", "grconvnet", "se_resunet", "tf_grasp"]

# models.md §2.1; FCG-Net and SE-ResUNet without their never-used layers (SPEC §9):
# FCG-Net 2,191,588 / 2,194,180 minus res0+up3 (239,424); SE-ResUNet minus conv6 (82,976).
# TF-Grasp's spatial patch expansion has the same parameters as the reference's reshape.
PARAMS = {
    "ggcnn": {1: 62_420, 3: 67_604, 4: 70_196},
    "ggcnn2": {1: 66_676, 3: 70_548, 4: 72_484},
    "grconvnet": {1: 1_893_124, 3: 1_898_308, 4: 1_900_900},
    "fcgnet": {1: 2_186_404 - 239_424, 3: 1_952_164, 4: 1_954_756},
    "se_resunet": {1: 16_396_484 - 82_976, 3: 16_318_692, 4: 16_321_284},
    "tf_grasp": {1: 6_809_804, 3: 6_811_340, 4: 6_812_108},
}
DEFAULT_SIZE = {"ggcnn": 300, "ggcnn2": 300}
# small inputs that every model's arithmetic accepts
SMALL = {"ggcnn": 36, "ggcnn2": 32, "grconvnet": 32, "fcgnet": 32, "se_resunet": 32, "tf_grasp": 64}
SMALL_WIDTH = {"ggcnn": 48, "ggcnn2": 40, "grconvnet": 40, "fcgnet": 44, "se_resunet": 48, "tf_grasp": 96}


def n_params(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


def inputs(modality: str, h: int, w: int, b: int = 2):
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(b, 3, h, w, generator=g)
    depth = 0.6 + 0.3 * torch.rand(b, 1, h, w, generator=g)
    return (None if modality == "depth" else rgb), (None if modality == "rgb" else depth)


def test_registry_lists_the_six_models():
    assert list_models() == ALL
    assert list_models("gg*") == ["ggcnn", "ggcnn2"]


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("in_channels", [1, 3, 4])
def test_parameter_counts(name, in_channels):
    m = create_model(name, in_channels=in_channels)
    assert n_params(m) == PARAMS[name][in_channels]
    assert m.in_channels == in_channels
    assert m.modality == {1: "depth", 3: "rgb", 4: "rgbd"}[in_channels]
    assert m.input_size == DEFAULT_SIZE.get(name, 224)


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("modality", ["rgb", "rgbd"])
def test_shapes_finite_and_every_parameter_gets_a_gradient(name, modality):
    torch.manual_seed(0)
    m = create_model(name, modality=modality, dropout=0.1 if name in ("grconvnet", "fcgnet", "se_resunet") else None)
    m.train()
    h, w = SMALL[name], SMALL_WIDTH[name]
    rgb, depth = inputs(modality, h, w)
    maps = m(rgb, depth)
    assert len(maps) == 4
    for t in maps:
        assert t.shape == (2, 1, h, w)
        assert torch.isfinite(t).all()
    sum(t.square().mean() for t in maps).backward()
    missing = [n for n, p in m.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, f"no gradient for {missing}"
    assert all(p.grad.abs().sum() > 0 for p in m.parameters()), "a parameter got an all-zero gradient"


@pytest.mark.parametrize("name", ALL)
def test_depth_only_and_channels_last(name):
    m = create_model(name, in_channels=1).eval()
    h = w = SMALL[name]
    _, depth = inputs("depth", h, w, b=1)
    with torch.no_grad():
        ref = m(None, depth).stack()
        m_cl = m.to(memory_format=torch.channels_last)
        out = m_cl(None, depth.contiguous(memory_format=torch.channels_last)).stack()
    assert out.shape == (1, 4, h, w)
    assert torch.allclose(ref, out, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("name", ALL)
def test_eval_is_deterministic_and_batch_independent(name):
    m = create_model(name).eval()
    h = w = SMALL[name]
    rgb, _ = inputs("rgb", h, w, b=2)
    with torch.no_grad():
        both = m(rgb).stack()
        one = m(rgb[1:]).stack()
    assert torch.allclose(both[1:], one, atol=1e-4, rtol=1e-4)


def test_ggcnn_refuses_sizes_that_are_not_multiples_of_12():
    m = create_model("ggcnn")
    with pytest.raises(ValueError, match="multiple of 12"):
        m(torch.rand(1, 3, 224, 224))
    with pytest.raises(ValueError, match="multiple of 12"):
        m(torch.rand(1, 3, 36, 40))
    assert m(torch.rand(1, 3, 24, 24)).quality.shape == (1, 1, 24, 24)
    from qfaap.errors import ConfigError

    with pytest.raises(ConfigError, match="multiple of 12"):
        create_model("ggcnn", input_size=224)


@pytest.mark.parametrize("name", ["ggcnn2", "grconvnet", "fcgnet", "se_resunet", "tf_grasp"])
def test_other_models_name_their_size_rule(name):
    m = create_model(name)
    with pytest.raises(ValueError, match=f"multiple of {m.size_multiple}"):
        m(torch.rand(1, 3, 66, 66))


def test_channel_size_scales_the_configurable_cnns():
    # models.md §5: GR-ConvNet c=16 has 479,156 parameters (rgbd)
    assert n_params(create_model("grconvnet", in_channels=4, channel_size=16)) == 479_156
    assert n_params(create_model("ggcnn", channel_size=16)) < n_params(create_model("ggcnn"))
    for name in ("fcgnet", "se_resunet"):
        with pytest.raises(Exception, match="channel_size must be 32"):
            create_model(name, channel_size=16)


def test_weight_sharing_is_kept():
    """FCG-Net runs one CSP block five times; SE-ResUNet reuses seres2/seres3 in the decoder."""
    fcg = create_model("fcgnet")
    calls = []
    hook = fcg.resbody.register_forward_hook(lambda *a: calls.append(1))
    fcg.eval()(torch.rand(1, 3, 32, 32))
    hook.remove()
    assert len(calls) == 5
    se = create_model("se_resunet").eval()
    counts = {"seres2": 0, "seres3": 0}
    hooks = [getattr(se, k).register_forward_hook(lambda *a, k=k: counts.__setitem__(k, counts[k] + 1))
             for k in counts]
    se(torch.rand(1, 3, 32, 32))
    for h in hooks:
        h.remove()
    assert counts == {"seres2": 2, "seres3": 2}


def test_tf_grasp_patch_expand_is_spatial():
    """Each token's sub-pixels land in that token's own f×f block (not a wrapped row)."""
    from qfaap.models.tf_grasp import PatchExpand

    for factor, dim in ((2, 8), (4, 8)):
        pe = PatchExpand(dim, factor)
        h, w = 3, 5
        x = torch.zeros(1, h * w, dim)
        i, j = 1, 3
        x[0, i * w + j] = torch.randn(dim)
        out = pe(x, h, w).reshape(1, h * factor, w * factor, -1)
        nz = out.abs().sum(-1)[0] > 0
        expect = torch.zeros_like(nz)
        expect[i * factor:(i + 1) * factor, j * factor:(j + 1) * factor] = True
        assert torch.equal(nz, expect)


def test_tf_grasp_window_attention_is_local():
    """A change in one 32×32 corner reaches only its window neighbourhood after one W-MSA block."""
    from qfaap.models.tf_grasp import SwinBlock

    torch.manual_seed(0)
    blk = SwinBlock(dim=8, num_heads=2, window_size=7, shifted=False).eval()
    h = w = 14
    x = torch.randn(1, h * w, 8)
    y0 = blk(x, h, w)
    x2 = x.clone()
    x2[0, 0] += 1.0  # token (0, 0) sits in the top-left 7×7 window
    y1 = blk(x2, h, w)
    changed = ((y1 - y0).abs().sum(-1) > 1e-6).reshape(h, w)
    assert changed[:7, :7].any() and not changed[7:].any() and not changed[:, 7:].any()
    # the shifted block's mask keeps the wrapped-around regions apart: the bottom-right corner
    # token, rolled next to the top-left corner, must not influence it
    sblk = SwinBlock(dim=8, num_heads=2, window_size=7, shifted=True).eval()
    x3 = x.clone()
    x3[0, h * w - 1] += 1.0
    changed = ((sblk(x3, h, w) - sblk(x, h, w)).abs().sum(-1) > 1e-6).reshape(h, w)
    assert changed[-1, -1] and not changed[0, 0]


def test_tf_grasp_padding_equals_attention_over_real_tokens():
    """At a map size that needs padding (10 → 14), each window attends over its real tokens only."""
    from qfaap.models.tf_grasp import SwinBlock

    torch.manual_seed(0)
    dim, heads, ws, h, w = 8, 2, 7, 10, 10
    blk = SwinBlock(dim=dim, num_heads=heads, window_size=ws, shifted=False).eval()
    x = torch.randn(1, h * w, dim)
    with torch.no_grad():
        got = blk(x, h, w)
        # brute force: the attention branch window by window on the real tokens
        xn = blk.norm1(x).reshape(h, w, dim)
        bias = blk.attn.position_bias()  # heads, 49, 49
        attn_out = torch.zeros(h, w, dim)
        for r0 in (0, 7):
            for c0 in (0, 7):
                rows, cols = range(r0, min(r0 + ws, h)), range(c0, min(c0 + ws, w))
                pos = [(r, c) for r in rows for c in cols]
                local = torch.tensor([(r - r0) * ws + (c - c0) for r, c in pos])
                t = torch.stack([xn[r, c] for r, c in pos])  # n, dim
                q, k, v = blk.attn.qkv(t).reshape(len(pos), 3, heads, dim // heads).permute(1, 2, 0, 3)
                a = (q @ k.transpose(-1, -2)) * (dim // heads) ** -0.5 + bias[:, local][:, :, local]
                o = (a.softmax(-1) @ v).transpose(0, 1).reshape(len(pos), dim)
                o = blk.attn.proj(o)
                for n, (r, c) in enumerate(pos):
                    attn_out[r, c] = o[n]
        y = x + attn_out.reshape(1, h * w, dim)
        want = y + blk.mlp(blk.norm2(y))
    assert torch.allclose(got, want, atol=1e-5)
