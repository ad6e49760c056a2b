"""bf16 autocast against fp32 at small size (issue 13's faithfulness criteria), on a GG-CNN trained here.

bf16 runs here whether or not the CPU has it natively (emulated, slower), so
these tests hold on every machine. Criteria: PQGD's sign step agrees with
fp32's; Q-ACC within 1 point; the chosen grasp within 2 px in >= 95 % of the
decisions; a short training run reaching an O-ACC within 2 points of fp32's.

A short training run's O-ACC on a toy set jumps by several points from epoch
to epoch (a few held-out images flip), so two runs from scratch differ by
that noise in any precision. The training test therefore continues one
fp32-pretrained run for two epochs in fp32 and in bf16: what it compares is
what bf16 changes in the optimiser steps, which is what the criterion is about.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import shutil

import numpy as np
import pytest
import torch

from qfaap.attack.patch import save_patch
from qfaap.attack.pqgd import pqgd
from qfaap.cli import main
from qfaap.models.base import frozen
from qfaap.quality import masked_mean, normalize_quality
from qfaap.runtime.precision import network

pytestmark = pytest.mark.slow

SIZE = 48
FOUR = ["original", "original-sz", "qfaap", "noise-sz"]


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    """A GG-CNN trained 60 fp32 steps with ``train()`` on 240 toy scenes (120 held out), and its run folder."""
    from qfaap.data.synthetic import write_toy_cornell
    from qfaap.training.config import TrainConfig
    from qfaap.training.loop import train

    base = tmp_path_factory.mktemp("bf16")
    root = write_toy_cornell(base / "toy", 240, size=64, seed=0)
    cfg = TrainConfig(dataset="cornell", root=str(root), model="ggcnn", modality="rgb", input_size=SIZE,
                      channel_size=8, epochs=3, batches_per_epoch=20, batch_size=16, lr=3e-3, split_ratio=0.5,
                      augment=False, num_workers=0, device="cpu", precision="fp32", checkpoint_every=0,
                      progress=False, out=str(base / "pre"))
    train(cfg)
    return base, root, cfg


@pytest.fixture(scope="module")
def frames(pretrained):
    """Held-out images (B×3×H×W in [0, 1]) and a square hand-sized mask on each."""
    from qfaap.data import build_dataset

    _, root, _ = pretrained
    ds = build_dataset("cornell", root, split="val", modality="rgb", input_size=SIZE, augment=False,
                       split_ratio=0.5)
    rgb = torch.stack([ds[i]["rgb"] for i in range(48)])
    g = torch.Generator().manual_seed(0)
    mask = torch.zeros(len(rgb), 1, SIZE, SIZE, dtype=torch.bool)
    for i, (r, c) in enumerate(torch.randint(0, SIZE - 16, (len(rgb), 2), generator=g).tolist()):
        mask[i, :, r:r + 16, c:c + 16] = True
    return rgb, mask


def _model(pretrained):
    from qfaap.models.checkpoint import load_checkpoint

    base = pretrained[0]
    return load_checkpoint(base / "pre" / "best.pt", torch.device("cpu"))[0].eval()


def test_pqgd_sign_step_is_insensitive_to_bf16(pretrained, frames):
    model = _model(pretrained)
    rgb, mask = frames

    def grad(precision):
        x = rgb.clone().requires_grad_(True)
        with frozen(model, eval_mode=True), torch.enable_grad():
            q = normalize_quality(network(model, x, precision=precision).quality)
            (g,) = torch.autograd.grad(-masked_mean(q, mask).sum(), x)
        return g

    inside = mask.expand_as(rgb)
    agree = (grad("fp32").sign() == grad("bf16").sign())[inside].float().mean()
    assert agree >= 0.95, f"only {100 * float(agree):.1f} % of the sign steps agree"

    def gain(x):
        with torch.no_grad():
            return float((masked_mean(normalize_quality(model(x).quality), mask)
                          - masked_mean(normalize_quality(model(rgb).quality), mask)).mean())

    g32 = gain(pqgd(model, rgb, mask, iters=5, precision="fp32"))
    g16 = gain(pqgd(model, rgb, mask, iters=5, precision="bf16"))
    assert g32 > 0.01   # PQGD raised the hand's quality: the comparison is not between two no-ops
    assert abs(g16 - g32) <= 0.1 * g32, (g32, g16)


def test_chosen_grasp_within_2px_in_95_percent_of_decisions(pretrained, frames):
    from qfaap.policy.config import PolicyConfig
    from qfaap.policy.grasp_policy import QfaapPolicy

    model = _model(pretrained)
    rgb, mask = frames
    patch = torch.rand(3, 16, 16, generator=torch.Generator().manual_seed(3))
    grasps = {}
    for precision in ("fp32", "bf16"):
        policy = QfaapPolicy(model, patch, PolicyConfig(min_quality=-math.inf, pqgd_iters=5, precision=precision))
        assert policy.precision == precision
        grasps[precision] = []
        for i in range(len(rgb)):
            img = (rgb[i].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            outs = policy.run(img, None, mask[i, 0].numpy(), methods=FOUR)
            grasps[precision].append([outs[m].grasp[:2] for m in FOUR])
    a, b = np.array(grasps["fp32"]), np.array(grasps["bf16"])
    dist = np.hypot(*(a - b).reshape(-1, 2).T)
    assert (dist <= 2.0).mean() >= 0.95, f"{100 * (dist <= 2.0).mean():.1f} % within 2 px"


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_eval_q_acc_within_one_point(pretrained, capsys):
    base, root, _ = pretrained
    save_patch(base / "aqp", torch.rand(3, SIZE, SIZE, generator=torch.Generator().manual_seed(4)))
    res = {}
    for precision in ("fp32", "bf16"):
        out = base / f"eval-{precision}"
        assert main(["eval", "--checkpoint", str(base / "pre" / "best.pt"), "--patch", str(base / "aqp.png"),
                     "--dataset", "cornell", "--root", str(root), "--split", "all", "--limit", "96",
                     "--pqgd-iters", "5", "--batch-size", "8", "--device", "cpu", "--overlays", "0",
                     "--no-progress", "--precision", precision, "--out", str(out)]) == 0
        header = capsys.readouterr().out.splitlines()[0]
        assert ("bf16 autocast" in header) == (precision == "bf16") and ("fp32" in header) == (precision == "fp32")
        assert f"precision: {precision}" in (out / "config.yaml").read_text()
        res[precision] = {r["method"]: r for r in _rows(out / "results.csv")}
    assert set(res["fp32"]) == set(res["bf16"])
    for method, r32 in res["fp32"].items():
        r16 = res["bf16"][method]
        for key in ("q_acc", "q_acc_raw"):
            assert abs(float(r32[key]) - float(r16[key])) <= 0.01, (method, key, r32[key], r16[key])
    # PQGD did something, so equal Q-ACCs are not those of an idle attack
    assert float(res["fp32"]["AQP&PQGD"]["q_acc"]) > float(res["fp32"]["AQP"]["q_acc"])


def test_short_training_reaches_the_o_acc_of_fp32(pretrained):
    from qfaap.models.checkpoint import read_checkpoint
    from qfaap.training.loop import train

    base, _, cfg = pretrained
    pre = _rows(base / "pre" / "metrics.csv")[-1]
    last = {}
    for precision in ("fp32", "bf16"):
        out = base / f"more-{precision}"
        shutil.copytree(base / "pre", out)
        summary = train(dataclasses.replace(cfg, out=str(out), epochs=5, lr=1e-3, precision=precision),
                        resume=True)
        assert summary["precision"] == precision and summary["global_step"] == 100
        assert f"precision: {precision}" in (out / "config.yaml").read_text()
        assert read_checkpoint(out / "last.pt")["train_config"]["precision"] == precision
        last[precision] = _rows(out / "metrics.csv")[-1]
    l32, l16 = float(last["fp32"]["val_loss"]), float(last["bf16"]["val_loss"])
    assert l32 < float(pre["val_loss"]) and l16 < float(pre["val_loss"])   # both runs went on learning
    assert abs(l16 - l32) <= 0.01 * l32, (l32, l16)
    assert int(last["bf16"]["val_images"]) == 120
    assert abs(float(last["fp32"]["o_acc"]) - float(last["bf16"]["o_acc"])) <= 0.02, (last["fp32"]["o_acc"],
                                                                                       last["bf16"]["o_acc"])
