"""The GraspModel interface: preprocessing, loss, frozen(), registry behaviour."""

import pytest
import torch
import torch.nn.functional as F

from qfaap.errors import ConfigError
from qfaap.models import GraspMaps, compute_loss, create_model, frozen, list_models
from qfaap.models.base import normalise_depth, normalise_rgb


def test_unknown_model_lists_known_ones():
    with pytest.raises(ConfigError) as exc:
        create_model("resnet50")
    for name in list_models():
        assert name in str(exc.value)


def test_none_kwargs_are_dropped_and_bad_kwargs_named():
    m = create_model("ggcnn", in_channels=3, channel_size=None, dropout=None)
    assert m.model_kwargs == {"in_channels": 3}
    with pytest.raises(ConfigError, match="ggcnn"):
        create_model("ggcnn", not_an_option=1)


def test_modality_and_channels():
    assert create_model("ggcnn", modality="rgbd").in_channels == 4
    assert create_model("ggcnn", in_channels=1).modality == "depth"
    with pytest.raises(ConfigError):
        create_model("ggcnn", in_channels=4, modality="rgb")
    with pytest.raises(ConfigError):
        create_model("ggcnn", in_channels=2)


def test_preprocessing_matches_reference_normalisation():
    torch.manual_seed(0)
    rgb = torch.rand(2, 3, 24, 24)
    depth = 0.5 + torch.rand(2, 1, 24, 24) * 3
    x = normalise_rgb(rgb)
    assert torch.allclose(x.mean(dim=(1, 2, 3)), torch.zeros(2), atol=1e-6)
    # an RGB image in 0..255 divided by 255 minus its scalar mean, per image
    ref = rgb[1] - rgb[1].mean()
    assert torch.allclose(x[1], ref)
    d = normalise_depth(depth)
    assert d.min() >= -1 and d.max() <= 1
    assert torch.allclose(d[0], (depth[0] - depth[0].mean()).clamp(-1, 1))
    m = create_model("ggcnn", modality="rgbd")
    stacked = m.preprocess(rgb, depth)
    assert torch.equal(stacked[:, :1], d) and torch.equal(stacked[:, 1:], x)  # depth first


def test_missing_inputs_are_reported():
    with pytest.raises(ValueError, match="depth"):
        create_model("ggcnn", modality="rgbd")(torch.rand(1, 3, 24, 24))
    with pytest.raises(ValueError, match="rgb"):
        create_model("ggcnn")(None, torch.rand(1, 1, 24, 24))
    with pytest.raises(ValueError, match="depth model"):
        create_model("ggcnn", modality="depth")(torch.rand(1, 1, 24, 24))


def test_compute_loss_is_the_sum_of_four_terms():
    torch.manual_seed(0)
    maps = GraspMaps(*(torch.randn(2, 1, 8, 8) for _ in range(4)))
    target = torch.randn(2, 4, 8, 8)
    for kind, fn in (("smooth_l1", F.smooth_l1_loss), ("mse", F.mse_loss)):
        out = compute_loss(maps, target, kind=kind)
        terms = [fn(maps[i], target[:, i:i + 1]) for i in range(4)]
        assert torch.allclose(out["loss"], sum(terms))
        assert torch.allclose(out["width"], terms[3])
    assert not torch.allclose(compute_loss(maps, target)["loss"], compute_loss(maps, target, "mse")["loss"])
    with pytest.raises(ValueError, match="shape"):
        compute_loss(maps, torch.randn(2, 4, 9, 9))
    with pytest.raises(ValueError, match="loss kind"):
        compute_loss(maps, target, kind="l1")


def test_frozen_restores_flags_and_gives_input_gradient_only():
    m = create_model("ggcnn")
    first = next(m.parameters())
    first.requires_grad_(False)  # a flag that must come back as it was
    m.train()
    rgb = torch.rand(1, 3, 24, 24, requires_grad=True)
    with frozen(m, eval_mode=True):
        assert not any(p.requires_grad for p in m.parameters())
        assert not m.training
        m(rgb).quality.mean().backward()
    assert rgb.grad is not None and rgb.grad.abs().sum() > 0
    assert all(p.grad is None for p in m.parameters())
    assert m.training and not first.requires_grad
    assert all(p.requires_grad for p in list(m.parameters())[1:])


def test_predict_is_inference_only_and_keeps_mode():
    m = create_model("ggcnn")
    m.train()
    out = m.predict(torch.rand(1, 3, 24, 24))
    assert out.quality.shape == (1, 1, 24, 24) and not out.quality.requires_grad
    assert m.training
