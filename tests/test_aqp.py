"""AQP placement and loss: synthetic arrays and hand-computed values."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from qfaap.attack.loss import aqp_loss, total_variation
from qfaap.attack.patch import Placement, apply_patch, paste_in_mask, placement_boxes, sample_placements
from qfaap.errors import AttackError
from qfaap.quality import masked_max, masked_mean, masked_min, masked_var, normalize_quality, ring_masks


def test_patch_of_ones_on_zeros_area_inside_and_untouched_outside():
    g = torch.Generator().manual_seed(0)
    b, h, w, s = 64, 40, 48, 32
    images = torch.zeros(b, 3, h, w)
    patch = torch.ones(3, s, s)
    pl = sample_placements(b, generator=g)
    patched, mask = apply_patch(images, patch, pl)
    top, left, side = placement_boxes(pl, s, h, w)
    assert mask.shape == (b, 1, h, w) and mask.dtype == torch.bool
    area = mask.sum(dim=(1, 2, 3))
    assert torch.equal(area, side * side)
    assert torch.equal(side, torch.round(pl.scale * s).long().clamp(1, min(h, w)))
    # fully inside: the square's bounding box matches (top, left, side) and lies in the image
    assert bool(((top >= 0) & (left >= 0) & (top + side <= h) & (left + side <= w)).all())
    rows = mask.any(dim=3).squeeze(1)
    cols = mask.any(dim=2).squeeze(1)
    assert torch.equal(rows.float().argmax(1), top) and torch.equal(cols.float().argmax(1), left)
    # a constant patch stays 1 inside (up to resampling round-off); outside stays exactly 0
    inside = patched[mask.expand_as(patched)]
    assert torch.allclose(inside, torch.ones_like(inside), atol=1e-5)
    assert bool((patched[~mask.expand_as(patched)] == 0).all())


def test_outside_pixels_are_bitwise_the_input():
    g = torch.Generator().manual_seed(1)
    images = torch.rand(8, 3, 30, 30, generator=g)
    patch = torch.rand(3, 30, 30, generator=g)
    patched, mask = apply_patch(images, patch, sample_placements(8, generator=g))
    out = ~mask.expand_as(images)
    assert torch.equal(patched[out], images[out])


def test_placement_extremes_reach_every_edge():
    pl = Placement(torch.tensor([0.5, 0.5, 1.0]), torch.tensor([0.0, 0.999999, 0.3]),
                   torch.tensor([0.0, 0.999999, 0.7]))
    top, left, side = placement_boxes(pl, 20, 20, 20)
    assert side.tolist() == [10, 10, 20]
    assert top.tolist() == [0, 10, 0] and left.tolist() == [0, 10, 0]  # bottom/right edge reachable


def test_warp_equals_interpolate_and_paste():
    g = torch.Generator().manual_seed(2)
    images = torch.rand(5, 3, 36, 40, generator=g)
    patch = torch.rand(3, 24, 24, generator=g)
    pl = sample_placements(5, generator=g)
    patched, _ = apply_patch(images, patch, pl)
    top, left, side = placement_boxes(pl, 24, 36, 40)
    for i in range(5):  # per-sample reference: resize then paste
        t, l, s = int(top[i]), int(left[i]), int(side[i])
        ref = images[i].clone()
        ref[:, t:t + s, l:l + s] = F.interpolate(patch[None], size=(s, s), mode="bilinear",
                                                 align_corners=False)[0]
        assert torch.allclose(patched[i], ref, atol=1e-5)


def test_apply_patch_is_differentiable_wrt_patch():
    patch = torch.rand(3, 16, 16, requires_grad=True)
    pl = Placement(torch.tensor([0.5]), torch.tensor([0.2]), torch.tensor([0.2]))
    patched, mask = apply_patch(torch.zeros(1, 3, 20, 20), patch, pl)
    patched.sum().backward()
    assert patch.grad is not None and patch.grad.abs().sum() > 0


def test_sample_placements_reproducible_and_in_range():
    a = sample_placements(100, generator=torch.Generator().manual_seed(5))
    b = sample_placements(100, generator=torch.Generator().manual_seed(5))
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert float(a.scale.min()) >= 0.1 and float(a.scale.max()) <= 1.0
    assert float(a.fy.min()) >= 0 and float(a.fy.max()) < 1
    with pytest.raises(AttackError):
        sample_placements(3, scale_range=(0.0, 1.0))


def test_paste_in_mask_uses_frame_sized_patch():
    images = torch.zeros(2, 3, 8, 8)
    patch = torch.ones(3, 4, 4)
    mask = torch.zeros(2, 8, 8, dtype=torch.bool)
    mask[0, 2:5, 3] = True
    out = paste_in_mask(images, patch, mask)
    assert float(out[0].sum()) == 3 * 3 and float(out[1].sum()) == 0
    with pytest.raises(AttackError):
        paste_in_mask(images, patch, torch.zeros(3, 8, 8))


# ---------------------------------------------------------------------------- statistics


def _tiny():
    q = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]]).view(1, 1, 3, 3)
    m = torch.zeros(1, 1, 3, 3, dtype=torch.bool)
    m[0, 0, 0, 0] = m[0, 0, 0, 1] = m[0, 0, 1, 1] = True  # values 1, 2, 5
    return q, m


def test_masked_statistics_hand_computed():
    q, m = _tiny()
    assert masked_mean(q, m).item() == pytest.approx(8 / 3)
    assert masked_var(q, m).item() == pytest.approx(((1 - 8 / 3) ** 2 + (2 - 8 / 3) ** 2 + (5 - 8 / 3) ** 2) / 3)
    assert masked_min(q, m).item() == 1.0
    assert masked_max(q, ~m).item() == 9.0
    empty = torch.zeros_like(m)
    assert masked_mean(q, empty).item() == 0.0 and masked_min(q, empty).item() == float("inf")


def test_normalize_quality():
    q, _ = _tiny()
    n = normalize_quality(q)
    assert n.min().item() == 0.0 and n.max().item() == pytest.approx(1.0, abs=1e-6)
    assert torch.equal(normalize_quality(q, "none"), q)
    const = torch.full((1, 1, 2, 2), 3.0)
    assert torch.isfinite(normalize_quality(const)).all() and normalize_quality(const).abs().max() == 0
    with pytest.raises(AttackError):
        normalize_quality(q, "sigmoid")


def test_total_variation_hand_computed():
    p = torch.tensor([[[0.0, 1.0], [1.0, 3.0]]])  # 1×2×2
    # horizontal |1-0|, |3-1| -> mean 1.5; vertical |1-0|, |3-1| -> mean 1.5
    assert total_variation(p).item() == pytest.approx(3.0)
    assert total_variation(p, "reference").item() == pytest.approx((3.0 + 2e-6 + 3.0 + 2e-6) / 4)


def test_paper_loss_hand_computed():
    q, m = _tiny()
    patch = torch.tensor([[[0.0, 1.0], [1.0, 3.0]]]).expand(3, 2, 2)
    out = aqp_loss(q, m, patch, quality_norm="none")
    mean, var = 8 / 3, ((1 - 8 / 3) ** 2 + (2 - 8 / 3) ** 2 + (5 - 8 / 3) ** 2) / 3
    assert out.quality.item() == pytest.approx(-mean + 0.1 * var)
    assert out.diff.item() == pytest.approx(abs(1 - 9))
    assert out.tv.item() == pytest.approx(3.0)
    assert out.total.item() == pytest.approx(-mean + 0.1 * var + 0.1 * 3.0 + 0.5 * 8)
    # minmax: q -> (q-1)/8: region {0, 1/8, 4/8}, outside max 1
    outn = aqp_loss(q, m, patch)
    mn, vn = 5 / 24, ((0 - 5 / 24) ** 2 + (1 / 8 - 5 / 24) ** 2 + (4 / 8 - 5 / 24) ** 2) / 3
    assert outn.quality.item() == pytest.approx(-mn + 0.1 * vn, abs=1e-5)
    assert outn.diff.item() == pytest.approx(1.0, abs=1e-5)


def test_reference_loss_hand_computed():
    q, m = _tiny()
    patch = torch.tensor([[[0.0, 1.0], [1.0, 3.0]]]).expand(3, 2, 2)
    out = aqp_loss(q, m, patch, quality_norm="none", variant="reference")
    zq = torch.tensor([1.0, 2.0, 0, 0, 5.0, 0, 0, 0, 0])
    full_mean = 8 / 9
    var = zq.var().item()  # unbiased, over the whole zero-filled map
    tv = 3 * 2 * (3.0 + 2e-6) / 12  # both TV sums over the 3 channels / numel (12)
    assert out.quality.item() == pytest.approx(-full_mean + 0.1 * var)
    assert out.diff.item() == pytest.approx(abs(0 - 9))  # the zero-filled min is 0
    assert out.total.item() == pytest.approx(-full_mean + 0.1 * var + 0.1 * 9 + 0.5 * max(tv, 0.1))


def test_reference_variance_is_detached_paper_variance_is_not():
    q = torch.rand(2, 1, 6, 6, requires_grad=True)
    m = torch.zeros(2, 1, 6, 6, dtype=torch.bool)
    m[:, :, 1:4, 1:4] = True
    patch = torch.rand(3, 4, 4)
    # α only changes the paper loss's gradient
    g = [torch.autograd.grad(aqp_loss(q, m, patch, alpha=a, quality_norm="none").total, q)[0] for a in (0.0, 1.0)]
    assert not torch.allclose(g[0], g[1])
    ref = aqp_loss(q, m, patch, variant="reference", quality_norm="none")
    (gr,) = torch.autograd.grad(ref.total, q)
    # reference gradient: -1/numel inside the mask from the mean, plus L_d's push on the outside max only
    inside = gr[m.expand_as(gr)]
    assert torch.allclose(inside, torch.full_like(inside, -1 / (2 * 36)))


def test_loss_whole_image_patch_has_zero_diff_not_inf():
    q = torch.rand(1, 1, 4, 4)
    m = torch.ones(1, 1, 4, 4, dtype=torch.bool)
    out = aqp_loss(q, m, torch.rand(3, 4, 4))
    assert torch.isfinite(out.total) and out.diff.item() == 0.0


def test_loss_gradient_reaches_patch_through_placement():
    patch = torch.rand(3, 8, 8, requires_grad=True)
    images = torch.rand(2, 3, 12, 12)
    pl = Placement(torch.tensor([0.5, 1.0]), torch.tensor([0.1, 0.0]), torch.tensor([0.5, 0.0]))
    patched, mask = apply_patch(images, patch, pl)
    quality = patched.mean(1, keepdim=True)  # a stand-in "model"
    aqp_loss(quality, mask, patch).total.backward()
    assert patch.grad is not None and torch.isfinite(patch.grad).all() and patch.grad.abs().sum() > 0


def test_ring_term_band_and_constant_range():
    m = torch.zeros(1, 1, 9, 9, dtype=torch.bool)
    m[0, 0, 4, 4] = True
    band = ring_masks(m, 1)
    assert band.sum().item() == 8 and not bool((band & m).any())
    # the band holds the image maximum: the ring gradient must still be non-zero (range held constant)
    q = torch.zeros(1, 1, 9, 9)
    q[0, 0, 3, 3] = 2.0
    q.requires_grad_(True)
    out = aqp_loss(q, m, torch.rand(3, 4, 4), ring_weight=1.0, ring_px=1, alpha=0, beta=0, gamma=0)
    assert out.ring.item() == pytest.approx(1.0, abs=1e-5)
    (g,) = torch.autograd.grad(out.total - out.quality, q)
    assert g[0, 0, 3, 3].item() > 0
    with pytest.raises(AttackError):
        ring_masks(m, 0)


def test_loss_argument_errors():
    q, m = _tiny()
    with pytest.raises(AttackError, match="variant"):
        aqp_loss(q, m, torch.rand(3, 2, 2), variant="other")
    with pytest.raises(AttackError, match="quality"):
        aqp_loss(q[0], m, torch.rand(3, 2, 2))


def test_empty_masks_are_left_out_of_the_loss():
    q = torch.rand(2, 1, 6, 6, requires_grad=True)
    m = torch.zeros(2, 1, 6, 6, dtype=torch.bool)
    m[0, :, 1:4, 1:4] = True  # image 1 has no patch (e.g. a hand outside the frame)
    patch = torch.rand(3, 4, 4)
    both = aqp_loss(q, m, patch, ring_weight=1.0, ring_px=1)
    first = aqp_loss(q[:1], m[:1], patch, ring_weight=1.0, ring_px=1)
    assert torch.isfinite(both.total)
    assert both.quality.item() == pytest.approx(first.quality.item())
    assert both.diff.item() == pytest.approx(first.diff.item())
    (g,) = torch.autograd.grad(both.total, q)
    assert torch.isfinite(g).all() and g[1].abs().sum() == 0


# ---------------------------------------------------------------------------- gradients of each term


def _stand_in_model():
    torch.manual_seed(3)
    return torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3, padding=1), torch.nn.Tanh(),
                               torch.nn.Conv2d(4, 1, 3, padding=1), torch.nn.Sigmoid()).requires_grad_(False)


def _patch_terms(variant="paper", patch=None, **kw):
    """Every loss piece of one batch, as a function of a leaf patch: ``(terms, patch)``."""
    net = _stand_in_model()
    g = torch.Generator().manual_seed(4)
    patch = (torch.rand(3, 10, 10, generator=g) if patch is None else patch).clone().requires_grad_(True)
    images = torch.rand(3, 3, 16, 16, generator=g)
    pl = Placement(torch.tensor([0.6, 0.8, 1.0]), torch.tensor([0.1, 0.5, 0.9]), torch.tensor([0.7, 0.2, 0.4]))
    patched, mask = apply_patch(images, patch, pl)
    return aqp_loss(net(patched), mask, patch, variant=variant, **kw), patch


def _grad(value, patch):
    (g,) = torch.autograd.grad(value, patch, retain_graph=True, allow_unused=True)
    return torch.zeros_like(patch) if g is None else g


@pytest.mark.parametrize("quality_norm", ["minmax", "none"])
def test_every_paper_term_sends_a_gradient_to_the_patch(quality_norm):
    # mean, variance (as the α-part of L_q), TV and L_d: a detached term would give exactly 0
    terms, patch = _patch_terms(quality_norm=quality_norm, alpha=0.0)
    terms_a, patch_a = _patch_terms(quality_norm=quality_norm, alpha=1.0)
    g_mean = _grad(terms.quality, patch)
    g_var = _grad(terms_a.quality, patch_a) - g_mean  # the α·Var part alone
    for name, g in (("mean", g_mean), ("variance", g_var), ("tv", _grad(terms.tv, patch)),
                    ("diff", _grad(terms.diff, patch))):
        assert torch.isfinite(g).all() and float(g.abs().sum()) > 1e-6, f"{name} term sends no gradient"
    # and the total really contains each with its weight: total = L_q + 0.1·TV + 0.5·L_d
    assert terms.total.item() == pytest.approx(terms.quality.item() + 0.1 * terms.tv.item() + 0.5 * terms.diff.item())


def test_reference_quirks_zero_min_detached_variance_swapped_weights_tv_floor():
    rough = torch.rand(3, 10, 10, generator=torch.Generator().manual_seed(5))  # TV ≈ 2/3 > 0.1
    ref, patch = _patch_terms("reference", patch=rough, quality_norm="none")
    # zero-valued min: the min over the zero-filled map is 0, so L_d = mean(max outside)
    g = torch.Generator().manual_seed(4)  # the same images and placements as _patch_terms
    images = torch.rand(3, 3, 16, 16, generator=g)
    pl = Placement(torch.tensor([0.6, 0.8, 1.0]), torch.tensor([0.1, 0.5, 0.9]), torch.tensor([0.7, 0.2, 0.4]))
    patched, mask = apply_patch(images, rough, pl)
    net_q = _stand_in_model()(patched)
    out_max = torch.where(~mask, net_q, torch.zeros(())).amax(dim=(1, 2, 3))
    assert ref.diff.item() == pytest.approx(out_max.mean().item(), abs=1e-6)
    assert float(net_q[mask].min()) > 0  # (so a true minimum inside would not be 0)
    # swapped weights: total = L_q + 0.1·L_d + 0.5·max(TV, 0.1); α, β, γ are ignored
    assert ref.tv.item() > 0.1
    assert ref.total.item() == pytest.approx(ref.quality.item() + 0.1 * ref.diff.item() + 0.5 * ref.tv.item(),
                                             abs=1e-6)
    other, _ = _patch_terms("reference", patch=rough, quality_norm="none", alpha=5.0, beta=3.0, gamma=2.0)
    assert other.total.item() == pytest.approx(ref.total.item())
    # detached variance: the gradient of L_q is that of the full-map mean alone
    zq_mean = lambda p: -torch.where(mask, _stand_in_model()(apply_patch(images, p, pl)[0]),  # noqa: E731
                                     torch.zeros(())).mean()
    p2 = rough.clone().requires_grad_(True)
    assert torch.allclose(_grad(ref.quality, patch), _grad(zq_mean(p2), p2), atol=1e-7)
    # TV floor: a smooth patch (TV < 0.1) gets no TV gradient and contributes 0.5·0.1 exactly
    smooth = torch.full((3, 10, 10), 0.5) + 0.001 * rough
    ref_s, patch_s = _patch_terms("reference", patch=smooth, quality_norm="none")
    assert ref_s.tv.item() < 0.1
    assert ref_s.total.item() == pytest.approx(ref_s.quality.item() + 0.1 * ref_s.diff.item() + 0.05, abs=1e-6)
    g_total = _grad(ref_s.total, patch_s)
    g_no_tv = _grad(ref_s.quality + 0.1 * ref_s.diff, patch_s)
    assert torch.allclose(g_total, g_no_tv, atol=1e-9)
    assert not torch.allclose(_grad(ref.total, patch), _grad(ref.quality + 0.1 * ref.diff, patch))  # above it: a TV gradient


# ---------------------------------------------------------------------------- patch files


def test_load_patch_converts_gray_rgba_and_size_with_a_warning(tmp_path):
    import cv2
    import numpy as np

    from qfaap.attack.patch import load_patch

    rgb = np.random.default_rng(0).integers(0, 256, (12, 12, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb[:, :, ::-1])
    ref = load_patch(tmp_path / "rgb.png")
    assert ref.shape == (3, 12, 12)
    assert torch.equal(ref, torch.from_numpy(rgb).permute(2, 0, 1).float() / 255)

    cv2.imwrite(str(tmp_path / "gray.png"), rgb[:, :, 0])
    with pytest.warns(UserWarning, match="grayscale"):
        gray = load_patch(tmp_path / "gray.png")
    assert gray.shape == (3, 12, 12) and torch.equal(gray[0], gray[2])

    rgba = np.concatenate([rgb[:, :, ::-1], np.full((12, 12, 1), 7, np.uint8)], axis=2)
    cv2.imwrite(str(tmp_path / "rgba.png"), rgba)
    with pytest.warns(UserWarning, match="alpha"):
        assert torch.equal(load_patch(tmp_path / "rgba.png"), ref)

    with pytest.warns(UserWarning, match="resized to 20"):
        big = load_patch(tmp_path / "rgb.png", size=20)
    assert big.shape == (3, 20, 20) and float(big.min()) >= 0 and float(big.max()) <= 1
    cv2.imwrite(str(tmp_path / "wide.png"), np.zeros((8, 12, 3), np.uint8))
    with pytest.raises(AttackError, match="square"):
        load_patch(tmp_path / "wide.png")
    with pytest.warns(UserWarning, match="resized"):
        assert load_patch(tmp_path / "wide.png", size=12).shape == (3, 12, 12)
    (tmp_path / "junk.png").write_bytes(b"not an image")
    with pytest.raises(AttackError, match="junk.png"):
        load_patch(tmp_path / "junk.png")
