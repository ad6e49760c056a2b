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
