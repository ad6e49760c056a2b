"""A tiny model checkpoint and patch for the protocol tests (written per test session, never shipped)."""

from __future__ import annotations

import pytest

pytest.importorskip("pybullet")
pytest.importorskip("pybullet_data")

#: the render size of the trial tests: the simulator's 224 view (GG-CNN needs a multiple of 12)
SIZE = 228


@pytest.fixture(scope="session")
def tiny_assets(tmp_path_factory):
    import torch

    from qfaap.aqp import save_patch
    from qfaap.models import create_model, save_checkpoint

    d = tmp_path_factory.mktemp("assets")
    torch.manual_seed(0)
    save_checkpoint(d / "model.pt", create_model("ggcnn", in_channels=3, channel_size=4, input_size=SIZE))
    save_patch(d / "aqp", torch.rand(3, 32, 32, generator=torch.Generator().manual_seed(0)))
    return d / "model.pt", d / "aqp.png"
