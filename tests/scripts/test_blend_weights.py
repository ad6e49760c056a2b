"""scripts/blend_weights.py: a weight-space blend of a model and its fine-tuned copy."""

from __future__ import annotations

import pytest
import torch

from qfaap.errors import CheckpointError
from qfaap.models import create_model, load_checkpoint, save_checkpoint
from helpers import load_script


def _ckpt(path, seed: int, **kw):
    torch.manual_seed(seed)
    model = create_model("ggcnn", in_channels=3, input_size=48, **kw)
    save_checkpoint(path, model, optimizer={"state": {}})
    return model.state_dict()


def test_the_blend_is_the_interpolation_and_loads(tmp_path):
    blend = load_script("blend_weights")
    a, b = _ckpt(tmp_path / "a.pt", 0), _ckpt(tmp_path / "b.pt", 1)
    for alpha in (0.0, 0.25, 1.0):
        out = tmp_path / f"blend_{alpha}.pt"
        assert blend.main(["--base", str(tmp_path / "a.pt"), "--tuned", str(tmp_path / "b.pt"),
                           "--alpha", str(alpha), "--out", str(out)]) == 0
        model, data = load_checkpoint(out)
        sd = model.state_dict()
        for k, v in a.items():
            want = (1 - alpha) * v + alpha * b[k] if v.is_floating_point() else b[k]
            assert torch.allclose(sd[k], want, atol=1e-6), k
        assert data["blend"]["alpha"] == alpha and "optimizer" not in torch.load(out, weights_only=True)
    assert not torch.equal(a[next(iter(a))], b[next(iter(b))])      # the two really differ


def test_other_architectures_or_a_bad_alpha_are_refused(tmp_path, capsys):
    blend = load_script("blend_weights")
    _ckpt(tmp_path / "a.pt", 0)
    _ckpt(tmp_path / "wide.pt", 0, channel_size=8)
    argv = ["--base", str(tmp_path / "a.pt"), "--out", str(tmp_path / "x.pt")]
    assert blend.main([*argv, "--tuned", str(tmp_path / "wide.pt"), "--alpha", "0.5"]) == 2
    assert "model_kwargs" in capsys.readouterr().err and not (tmp_path / "x.pt").exists()
    assert blend.main([*argv, "--tuned", str(tmp_path / "a.pt"), "--alpha", "1.5"]) == 2
    assert "--alpha must be in [0, 1]" in capsys.readouterr().err
    with pytest.raises(CheckpointError, match="shape"):
        blend.blend_state_dicts({"w": torch.zeros(2)}, {"w": torch.zeros(3)}, 0.5)


def test_an_rgb_base_blends_with_its_rgbd_fine_tune(tmp_path, capsys):
    """The base is widened as --init widens it: alpha 0 is the rgb model whatever the depth, alpha 1 the tuned."""
    blend = load_script("blend_weights")
    torch.manual_seed(0)
    rgb = create_model("grconvnet", input_size=48, channel_size=8).eval()
    save_checkpoint(tmp_path / "rgb.pt", rgb)
    tuned = create_model("grconvnet", modality="rgbd", input_size=48, channel_size=8, depth_kind="height").eval()
    save_checkpoint(tmp_path / "tuned.pt", tuned)
    image, depth = torch.rand(2, 3, 48, 48), 0.7 + 0.05 * torch.rand(2, 1, 48, 48)
    outputs = {}
    for alpha in (0.0, 0.5, 1.0):
        out = tmp_path / f"b{alpha}.pt"
        assert blend.main(["--base", str(tmp_path / "rgb.pt"), "--tuned", str(tmp_path / "tuned.pt"),
                           "--alpha", str(alpha), "--out", str(out)]) == 0
        model, data = load_checkpoint(out)
        assert (model.modality, model.depth_kind, data["depth_kind"]) == ("rgbd", "height", "height")
        outputs[alpha] = model.eval()
    torch.testing.assert_close(outputs[0.0](image, depth).stack(), rgb(image).stack(), atol=1e-5, rtol=0)
    torch.testing.assert_close(outputs[1.0](image, depth).stack(), tuned(image, depth).stack(), atol=1e-5, rtol=0)
    first = next(k for k, v in tuned.state_dict().items() if v.dim() == 4 and v.shape[1] == 4)
    torch.testing.assert_close(outputs[0.5].state_dict()[first][:, 0], 0.5 * tuned.state_dict()[first][:, 0])
    # the other way round is no fine-tune of the base: refused
    assert blend.main(["--base", str(tmp_path / "tuned.pt"), "--tuned", str(tmp_path / "rgb.pt"), "--alpha", "0.5",
                       "--out", str(tmp_path / "x.pt")]) == 2
    assert "in_channels': 4" in capsys.readouterr().err and not (tmp_path / "x.pt").exists()
