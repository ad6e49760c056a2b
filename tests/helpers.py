"""Helpers shared by several test modules (``tests/`` is on ``sys.path`` via pytest's ``pythonpath``)."""

from __future__ import annotations

from pathlib import Path

import torch


def write_tiny_assets(folder: Path, *, input_size: int, patch_side: int = 16, channel_size: int | None = 4):
    """An untrained GG-CNN checkpoint and a random AQP PNG in ``folder``: ``(model.pt, aqp.png)``."""
    from qfaap.aqp import save_patch
    from qfaap.models import create_model, save_checkpoint

    torch.manual_seed(0)
    kw = {} if channel_size is None else {"channel_size": channel_size}
    save_checkpoint(folder / "model.pt", create_model("ggcnn", in_channels=3, input_size=input_size, **kw))
    save_patch(folder / "aqp", torch.rand(3, patch_side, patch_side, generator=torch.Generator().manual_seed(0)))
    return folder / "model.pt", folder / "aqp.png"
