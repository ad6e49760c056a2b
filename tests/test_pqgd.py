"""PQGD (SPEC §4): projection, mask confinement, input-only gradients, batching, validation."""

from __future__ import annotations

import pytest
import torch

from qfaap.attack.pqgd import pqgd
from qfaap.errors import AttackError
from qfaap.models import create_model
from qfaap.quality import masked_mean, normalize_quality

S = 36  # GG-CNN needs a multiple of 12


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return create_model("ggcnn", in_channels=3, channel_size=8, input_size=S)


def _inputs(b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(b, 3, S, S, generator=g)
    mask = torch.zeros(b, 1, S, S, dtype=torch.bool)
    mask[0, :, 4:20, 6:22] = True
    if b > 1:
        mask[1, :, 10:30, 2:12] = True
    if b > 2:
        mask[2, :, 0:S, 20:S] = True
    return rgb, mask


def test_projection_mask_and_range(model):
    rgb, mask = _inputs()
    rgb[:, :, :3] = 0.0  # pixels at the range edges: the [0, 1] clamp must bind
    rgb[:, :, -3:] = 1.0
    eps = 0.02
    out = pqgd(model, rgb, mask, iters=6, step=0.008, eps=eps)
    diff = (out - rgb).abs()
    m = mask.expand_as(rgb)
    assert float(diff[m].max()) <= eps + 1e-6
    assert float(diff[m].max()) >= eps - 1e-6  # 6 steps of 0.008 reach the ε-ball
    assert torch.equal(out[~m], rgb[~m])
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    assert not out.requires_grad


def test_steps_raise_masked_quality(model):
    rgb, mask = _inputs()
    out = pqgd(model, rgb, mask, iters=3, step=0.004, eps=8 / 255)
    with torch.no_grad():
        before = masked_mean(normalize_quality(model(rgb).quality), mask)
        after = masked_mean(normalize_quality(model(out).quality), mask)
    assert bool((after > before).all())


def test_one_step_is_a_sign_step(model):
    rgb, mask = _inputs(1)
    rgb = rgb.clamp(0.1, 0.9)  # keep away from the [0, 1] clamp
    out = pqgd(model, rgb, mask, iters=1, step=0.008)
    moved = (out - rgb).abs()[mask.expand_as(rgb)]
    assert torch.allclose(moved[moved > 0], torch.full_like(moved[moved > 0], 0.008), atol=1e-6)
    assert (moved > 0).float().mean() > 0.9


def test_empty_mask_and_zero_iters_are_no_ops(model):
    rgb, _ = _inputs()
    empty = torch.zeros(S, S, dtype=torch.bool)
    out = pqgd(model, rgb, empty, iters=5)
    assert torch.equal(out, rgb) and out is not rgb
    _, mask = _inputs()
    assert torch.equal(pqgd(model, rgb, mask, iters=0), rgb)


def test_on_iter_hands_over_each_iterate_equal_to_a_run_that_stops_there(model):
    rgb, mask = _inputs()
    seen = {}
    last = pqgd(model, rgb, mask, iters=4, on_iter=lambda k, x: seen.setdefault(k, x))
    assert sorted(seen) == [1, 2, 3, 4]
    for k, x in seen.items():
        assert not x.requires_grad
        assert torch.equal(x, pqgd(model, rgb, mask, iters=k))   # later iterations left it as it was
    assert torch.equal(seen[4], last)
    assert not torch.equal(seen[1], seen[2])


def test_flags_restored_no_weight_grad_and_mode_restored(model):
    params = list(model.parameters())
    params[0].requires_grad_(False)  # a mix of flags, to see each one restored
    flags = [p.requires_grad for p in params]
    model.train()
    rgb, mask = _inputs()
    pqgd(model, rgb, mask, iters=2)
    assert [p.requires_grad for p in params] == flags
    assert all(p.grad is None for p in params)
    assert model.training
    params[0].requires_grad_(True)
    model.eval()


def test_batched_equals_per_sample(model):
    rgb, mask = _inputs()
    batched = pqgd(model, rgb, mask, iters=3)
    single = torch.cat([pqgd(model, rgb[i:i + 1], mask[i:i + 1], iters=3) for i in range(3)])
    assert torch.allclose(batched, single, atol=1e-6)


def test_mask_shapes_broadcast(model):
    rgb, mask = _inputs(2)
    m2 = mask[0, 0]
    a = pqgd(model, rgb, m2, iters=1)
    b = pqgd(model, rgb, m2.expand(2, S, S).float(), iters=1)
    assert torch.equal(a, b)


def test_rgbd_model_depth_passes_through():
    torch.manual_seed(1)
    m = create_model("ggcnn", in_channels=4, channel_size=8, input_size=S)
    rgb, mask = _inputs(2)
    depth = 0.5 + 0.1 * torch.rand(2, 1, S, S)
    depth_copy = depth.clone()
    out = pqgd(m, rgb, mask, depth, iters=2)
    assert torch.equal(depth, depth_copy)
    assert not torch.equal(out, rgb)
    with pytest.raises(AttackError, match="depth"):
        pqgd(m, rgb, mask, iters=1)


@pytest.mark.parametrize("kwargs, match", [
    (dict(iters=-1), "iters"),
    (dict(iters=1.5), "iters"),
    (dict(step=0.0), "step"),
    (dict(step=float("nan")), "step"),
    (dict(eps=-0.1), "eps"),
    (dict(quality_norm="sigmoid"), "quality_norm"),
])
def test_argument_errors(model, kwargs, match):
    rgb, mask = _inputs(1)
    with pytest.raises(ValueError, match=match):
        pqgd(model, rgb, mask, **kwargs)


def test_input_errors(model):
    rgb, mask = _inputs(2)
    with pytest.raises(AttackError, match="rgb"):
        pqgd(model, rgb[:, :1], mask)
    with pytest.raises(AttackError, match="mask"):
        pqgd(model, rgb, torch.zeros(3, 1, S, S, dtype=torch.bool))
    with pytest.raises(AttackError, match="floating"):
        pqgd(model, (rgb * 255).to(torch.uint8), mask)
    depth_model = create_model("ggcnn", in_channels=1, channel_size=8, input_size=S)
    with pytest.raises(AttackError, match="depth only"):
        pqgd(depth_model, rgb, mask)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu(model):
    rgb, mask = _inputs()
    cpu = pqgd(model, rgb, mask, iters=2)
    gpu_model = create_model("ggcnn", in_channels=3, channel_size=8, input_size=S)
    gpu_model.load_state_dict(model.state_dict())
    gpu = pqgd(gpu_model.cuda(), rgb.cuda(), mask.cuda(), iters=2)
    assert gpu.device.type == "cuda"
    # sign steps can flip on near-zero gradients across devices: compare the fraction that agrees
    agree = (gpu.cpu() - cpu).abs().le(1e-5).float().mean()
    assert agree > 0.99


SMALL = {"ggcnn": 36, "ggcnn2": 32, "grconvnet": 32, "fcgnet": 32, "se_resunet": 32, "tf_grasp": 64}


@pytest.mark.parametrize("name", sorted(SMALL))
def test_every_zoo_model(name):
    from qfaap.models import list_models

    assert set(SMALL) == set(list_models())  # a new zoo model must be added here
    torch.manual_seed(0)
    m = create_model(name, in_channels=4)
    s = SMALL[name]
    g = torch.Generator().manual_seed(1)
    rgb = torch.rand(2, 3, s, s, generator=g)
    depth = 0.6 + 0.2 * torch.rand(2, 1, s, s, generator=g)
    mask = torch.zeros(2, 1, s, s, dtype=torch.bool)
    mask[0, :, 2:s // 2, 4:s - 4] = True
    mask[1, :, s // 3:, : s // 2] = True
    out = pqgd(m, rgb, mask, depth, iters=2)
    inside = mask.expand_as(rgb)
    assert torch.equal(out[~inside], rgb[~inside])
    assert float((out - rgb).abs()[inside].max()) <= 8 / 255 + 1e-6
    assert float((out - rgb).abs()[inside].max()) > 0
    assert all(p.grad is None and p.requires_grad for p in m.parameters())
    single = torch.cat([pqgd(m, rgb[i:i + 1], mask[i:i + 1], depth[i:i + 1], iters=2) for i in range(2)])
    # sign steps may flip where a gradient is ~0 and batched kernels round differently
    assert (single - out).abs().le(1e-6).float().mean() > 0.99


# ---------------------------------------------------------------------------- a trained model


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A GG-CNN trained a few seconds on toy scenes, and held-out images from them."""
    from helpers import train_tiny_ggcnn

    from qfaap.data import build_dataset
    from qfaap.data.synthetic import write_toy_cornell

    root = write_toy_cornell(tmp_path_factory.mktemp("pqgd") / "toy", 40, size=64, seed=0)
    model = train_tiny_ggcnn(root, input_size=48, steps=60)
    ds = build_dataset("cornell", root, split="val", modality="rgb", input_size=48, augment=False)
    rgb = torch.stack([ds[i]["rgb"] for i in range(len(ds))])
    return model, rgb


def test_trained_model_invariants_and_quality_rises(trained):
    from qfaap.attack.patch import apply_patch, sample_placements

    model, rgb = trained
    g = torch.Generator().manual_seed(0)
    x1, mask = apply_patch(rgb, torch.rand(3, 48, 48, generator=g),
                           sample_placements(rgb.shape[0], scale_range=(0.3, 0.6), generator=g))
    params = list(model.parameters())
    params[1].requires_grad_(False)  # a mix of flags: each must come back as it was
    flags = [p.requires_grad for p in params]
    eps = 8 / 255
    out = pqgd(model, x1, mask, iters=5)
    m = mask.expand_as(x1)
    assert torch.equal(out[~m], x1[~m])                        # nothing moves outside the mask
    assert float((out - x1).abs().max()) <= eps + 1e-6         # the ε-ball around x'
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    assert all(p.grad is None for p in params)
    assert [p.requires_grad for p in params] == flags
    params[1].requires_grad_(True)
    with torch.no_grad():
        for norm in ("minmax", "none"):
            before = masked_mean(normalize_quality(model(x1).quality, norm), mask)
            after = masked_mean(normalize_quality(model(out).quality, norm), mask)
            assert float(after.mean()) > float(before.mean()) + 0.01, norm
            assert float((after > before).float().mean()) >= 0.75, norm
    # iters=0 is the patched image itself, untouched
    zero = pqgd(model, x1, mask, iters=0)
    assert torch.equal(zero, x1) and zero is not x1


class _NaNQuality(torch.nn.Module):
    modality = "rgb"

    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 1, 3, padding=1)

    def forward(self, rgb, depth=None):
        q = self.conv(rgb)
        q = torch.where(q > 0, q, q / 0.0 * 0.0)  # NaN on part of the map
        return (q, q, q, q)


def test_non_finite_quality_leaves_pixels_in_place():
    torch.manual_seed(0)
    rgb, mask = _inputs(2)
    out = pqgd(_NaNQuality(), rgb, mask, iters=3)
    assert torch.isfinite(out).all()
    assert float((out - rgb).abs().max()) <= 8 / 255 + 1e-6
    assert torch.equal(out[~mask.expand_as(rgb)], rgb[~mask.expand_as(rgb)])
