"""Helpers shared by several test modules (``tests/`` is on ``sys.path`` via pytest's ``pythonpath``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import torch

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str) -> ModuleType:
    """``scripts/<name>.py`` imported as a module (scripts are not a package), freshly each call."""
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def write_tiny_assets(folder: Path, *, input_size: int, patch_side: int = 16, channel_size: int | None = 4):
    """An untrained GG-CNN checkpoint and a random AQP PNG in ``folder``: ``(model.pt, aqp.png)``."""
    from qfaap.attack.patch import save_patch
    from qfaap.models import create_model, save_checkpoint

    torch.manual_seed(0)
    kw = {} if channel_size is None else {"channel_size": channel_size}
    save_checkpoint(folder / "model.pt", create_model("ggcnn", in_channels=3, input_size=input_size, **kw))
    save_patch(folder / "aqp", torch.rand(3, patch_side, patch_side, generator=torch.Generator().manual_seed(0)))
    return folder / "model.pt", folder / "aqp.png"


def train_tiny_ggcnn(root: Path, *, input_size: int = 48, steps: int = 60, seed: int = 0):
    """A small RGB GG-CNN trained a few seconds on the toy Cornell scenes in ``root`` (eval mode).

    Trained, so its quality map responds to image content the way a real grasp
    network's does (an untrained one is nearly flat), which attack tests need.
    """
    from qfaap.data import build_dataset, collate_grasp_batch
    from qfaap.models import create_model
    from qfaap.models.base import compute_loss

    torch.manual_seed(seed)
    ds = build_dataset("cornell", root, split="train", modality="rgb", input_size=input_size, augment=False)
    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=True, collate_fn=collate_grasp_batch,
                                         generator=torch.Generator().manual_seed(seed))
    model = create_model("ggcnn", in_channels=3, channel_size=8, input_size=input_size)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    batches = [b for b in loader]
    model.train()
    for i in range(steps):
        b = batches[i % len(batches)]
        loss = compute_loss(model(b["rgb"]), b["target"])["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.zero_grad(set_to_none=True)
    return model.eval()


def write_toy_ocid(root: Path, n: int, *, size: int = 80, seed: int = 0, seqs: int = 3) -> Path:
    """``n`` procedural toy scenes (``qfaap.data.synthetic.toy_scene``) in the OCID_grasp layout, over ``seqs``
    sequences, as the simulator writes its clutter scenes; returns ``root``."""
    import numpy as np

    from qfaap.data import write_ocid_sample
    from qfaap.data.synthetic import toy_scene

    rng = np.random.default_rng(seed)
    for i in range(n):
        rgb, depth, rects = toy_scene(rng, size)
        write_ocid_sample(root, f"seq{i % seqs:02d}", f"scene{i:04d}", rgb, depth, rects)
    return Path(root)
