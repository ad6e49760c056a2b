"""End-to-end ``qfaap optimize-aqp`` on a toy dataset: files, metrics, resume, the extra options."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from qfaap.attack.patch import load_patch
from qfaap.cli import main

pytestmark = pytest.mark.slow

S = 48  # GG-CNN at a multiple of 12, small enough for a CPU test


@pytest.fixture(scope="module")
def fixture_run(tmp_path_factory):
    from qfaap.data.synthetic import write_toy_cornell
    from qfaap.models import create_model
    from qfaap.models.checkpoint import save_checkpoint

    base = tmp_path_factory.mktemp("aqp")
    root = write_toy_cornell(base / "toy", 40, size=64, seed=0)
    torch.manual_seed(0)
    ckpt = save_checkpoint(base / "ggcnn.pt", create_model("ggcnn", 3, channel_size=8, input_size=S))
    return base, root, ckpt


def _args(root, ckpt, out, *extra):
    return ["optimize-aqp", "--checkpoint", str(ckpt), "--dataset", "cornell", "--root", str(root),
            "--out", str(out), "--batch-size", "4", "--batches-per-epoch", "2", "--val-limit", "4",
            "--val-batch-size", "3", "--device", "cpu", "--lr-milestones", "2", *extra]


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_writes_patches_metrics_and_resumes_exactly(fixture_run, capsys):
    base, root, ckpt = fixture_run
    full, part = base / "full", base / "part"
    assert main(_args(root, ckpt, full, "--epochs", "3")) == 0
    out = capsys.readouterr().out
    assert "Q-ACC" in out and "epoch 3/3" in out and ", fp32; run folder" in out
    assert "precision: fp32" in (full / "config.yaml").read_text()
    for e in (1, 2, 3):
        png, pt = full / "patches" / f"epoch_{e:03d}.png", full / "patches" / f"epoch_{e:03d}.pt"
        assert png.is_file() and pt.is_file()
    p_png, p_pt = load_patch(full / "patches" / "epoch_003.png"), load_patch(full / "patches" / "epoch_003.pt")
    assert p_png.shape == (3, S, S) and float((p_png - p_pt).abs().max()) <= 0.5 / 255 + 1e-6  # lossless 8-bit
    assert (full / "aqp_best.png").is_file() and (full / "aqp_best.pt").is_file()
    assert (full / "qacc_per_epoch.png").is_file() and (full / "config.yaml").is_file()
    rows = _rows(full / "metrics.csv")
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    for r in rows:
        for k in ("q_acc", "q_acc_raw", "q_acc_pqgd", "q_acc_pqgd_raw"):
            assert 0.0 <= float(r[k]) <= 1.0
        assert int(r["steps"]) == 2 and int(r["val_images"]) == 4
    assert float(rows[0]["lr"]) == pytest.approx(0.03) and float(rows[2]["lr"]) == pytest.approx(0.003)
    best = torch.load(full / "aqp_best.pt", weights_only=True)
    assert best["epoch"] == int(rows[-1]["best_epoch"])
    assert best["metrics"]["q_acc"] == pytest.approx(max(float(r["q_acc"]) for r in rows))
    # the patch moved away from its initialisation and stayed in [0, 1]
    first = load_patch(full / "patches" / "epoch_001.pt")
    assert float(p_pt.min()) >= 0 and float(p_pt.max()) <= 1 and not torch.equal(first, p_pt)

    # 2 epochs, then --resume to 3: the same patch and the same metrics as the uninterrupted run
    assert main(_args(root, ckpt, part, "--epochs", "2")) == 0
    assert main(_args(root, ckpt, part, "--epochs", "3", "--resume")) == 0
    assert torch.equal(load_patch(part / "aqp_last.pt"), load_patch(full / "aqp_last.pt"))
    resumed = _rows(part / "metrics.csv")
    assert [r["q_acc"] for r in resumed] == [r["q_acc"] for r in rows]
    # a second run into the same folder without --resume is refused
    assert main(_args(root, ckpt, part, "--epochs", "3")) == 2
    assert "--resume" in capsys.readouterr().err


def _spy(monkeypatch):
    """Record every placement mask and every AQP loss call (inputs and total) while the command runs."""
    import qfaap.attack.loss as loss_mod
    import qfaap.attack.masks as masks_mod

    masks, losses = [], []
    real_place, real_loss = masks_mod.place_patch, loss_mod.aqp_loss

    def place(images, patch, rows, rects=None):
        out = real_place(images, patch, rows, rects)
        masks.append(out[1].detach().cpu().numpy()[:, 0].astype(bool))
        return out

    def loss(quality, mask, patch, **kw):
        out = real_loss(quality, mask, patch, **kw)
        losses.append((quality.detach().double().cpu().numpy()[:, 0], mask.detach().cpu().numpy()[:, 0].astype(bool),
                       patch.detach().double().cpu().numpy(), float(out.total.detach())))
        return out

    monkeypatch.setattr(masks_mod, "place_patch", place)
    monkeypatch.setattr(loss_mod, "aqp_loss", loss)
    return masks, losses


def _box_fill(m: np.ndarray) -> float:
    """Share of a mask's bounding box it fills (1 for an axis-aligned square)."""
    rows, cols = np.nonzero(m)
    return m.sum() / ((rows.max() - rows.min() + 1) * (cols.max() - cols.min() + 1))


def _band_max(q: np.ndarray, m: np.ndarray, px: int) -> float | None:
    """Largest q within ``px`` (Chebyshev) of the mask, outside it; None without such pixels."""
    import cv2

    band = cv2.dilate(m.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool) & ~m
    return float(q[band].max()) if band.any() else None


def _ring(q, m, px) -> float:
    """The neighbourhood term: mean over images of the band maximum."""
    rings = [r for r in (_band_max(qi, mi, px) for qi, mi in zip(q, m)) if r is not None]
    return float(np.mean(rings)) if rings else 0.0


def _reference_loss(q, m, patch, ring_weight, ring_px) -> float:
    """The authors' loss, as the docs state it (raw quality: --quality-norm none), in numpy."""
    zq = np.where(m, q, 0.0)
    l_q = -zq.mean() + 0.1 * np.mean([z.var(ddof=1) for z in zq])
    max_out = np.where(~m, q, 0.0).max(axis=(1, 2))
    l_d = np.abs(zq.min(axis=(1, 2)) - max_out).mean()
    dh, dv = patch[:, :, 1:] - patch[:, :, :-1], patch[:, 1:, :] - patch[:, :-1, :]
    tv = (np.abs(dh + 1e-6).sum() + np.abs(dv + 1e-6).sum()) / patch.size
    return l_q + 0.1 * l_d + 0.5 * max(tv, 0.1) + ring_weight * _ring(q, m, ring_px)


def _paper_loss(q, m, patch, alpha, beta, gamma) -> float:
    """Eq. 5-8 with the given weights (what a run that ignored --variant reference would minimise)."""
    per = []
    for qi, mi in zip(q, m):
        inside = qi[mi]
        per.append((-inside.mean() + alpha * inside.var(), abs(inside.min() - qi[~mi].max())))
    l_q, l_d = np.mean(per, axis=0)
    dh, dv = patch[:, :, 1:] - patch[:, :, :-1], patch[:, 1:, :] - patch[:, :-1, :]
    return l_q + beta * (np.abs(dh).mean() + np.abs(dv).mean()) + gamma * l_d


def test_hand_placement_and_the_reference_loss_reach_the_optimiser(fixture_run, monkeypatch):
    base, root, ckpt = fixture_run
    weights = ["--alpha", "0.7", "--beta", "0.9", "--gamma", "0.05"]   # the reference variant must ignore them
    masks, losses = _spy(monkeypatch)
    out = base / "hand"
    assert main(_args(root, ckpt, out, "--epochs", "1", "--placement", "hand", "--ring-weight", "1",
                      "--ring-px", "4", "--variant", "reference", "--quality-norm", "none", *weights)) == 0
    # hand silhouettes, not squares: every mask fills well under its bounding box
    fills = [_box_fill(m) for batch in masks for m in batch if m.any()]
    assert len(fills) >= 8 and max(fills) < 0.9, fills
    # each step minimised the authors' loss on exactly those masks, not the paper's with the given weights
    assert len(losses) == 2   # --batches-per-epoch 2
    for q, m, patch, total in losses:
        assert total == pytest.approx(_reference_loss(q, m, patch, 1.0, 4), rel=1e-4, abs=1e-5)
        assert abs(total - _paper_loss(q, m, patch, 0.7, 0.9, 0.05) - _ring(q, m, 4)) > 1e-3
    row = _rows(out / "metrics.csv")[0]
    assert float(row["loss"]) == pytest.approx(np.mean([x[3] for x in losses]), rel=1e-5)
    assert float(row["loss_ring"]) == pytest.approx(np.mean([_ring(x[0], x[1], 4) for x in losses]), rel=1e-4)

    # the default run places squares and minimises the paper's loss with the given weights (the same check fails
    # on the hand run above, and the reference formula fails here)
    masks.clear()
    losses.clear()
    assert main(_args(root, ckpt, base / "square", "--epochs", "1", "--quality-norm", "none", *weights)) == 0
    assert all(_box_fill(m) == 1.0 for batch in masks for m in batch if m.any())
    for q, m, patch, total in losses:
        assert total == pytest.approx(_paper_loss(q, m, patch, 0.7, 0.9, 0.05), rel=1e-4, abs=1e-5)
        assert abs(total - _reference_loss(q, m, patch, 0.0, 4)) > 1e-3


def test_best_by_ring_max_q_keeps_the_dullest_surroundings(fixture_run, capsys):
    base, root, ckpt = fixture_run
    out = base / "ring_best"
    assert main(_args(root, ckpt, out, "--epochs", "3", "--placement", "hand", "--ring-weight", "3",
                      "--ring-px", "4", "--best-metric", "ring_max_q")) == 0
    rows = _rows(out / "metrics.csv")
    ring = [float(r["ring_max_q"]) for r in rows]
    assert all(np.isfinite(ring))
    best = torch.load(out / "aqp_best.pt", weights_only=True)
    # the lowest ring quality wins (not the highest, as for the Q-ACC metrics)
    assert best["epoch"] == 1 + int(np.argmin(ring)) == int(rows[-1]["best_epoch"])
    assert best["metrics"]["ring_max_q"] == pytest.approx(min(ring))
    assert f"best ring_max_q {min(ring):.3f}" in capsys.readouterr().out
    # resuming under another selection metric would compare unlike scores: refused
    assert main(_args(root, ckpt, out, "--epochs", "4", "--placement", "hand", "--ring-weight", "3",
                      "--ring-px", "4", "--resume")) == 2
    assert "best_metric" in capsys.readouterr().err


def test_bad_inputs_exit_2(fixture_run, tmp_path, capsys):
    base, root, ckpt = fixture_run
    assert main(["optimize-aqp", "--checkpoint", str(ckpt), "--root", str(root), "--resume"]) == 2
    assert main(_args(root, tmp_path / "missing.pt", tmp_path / "o", "--epochs", "1")) == 2
    assert main(_args(root, ckpt, tmp_path / "o2", "--epochs", "1", "--pqgd-iters", "-1")) == 2
    err = capsys.readouterr().err
    assert "--resume needs --out" in err and "missing.pt" in err and "pqgd_iters must be >= 0" in err
    assert all(line.startswith("error: ") for line in err.strip().splitlines())
    assert not (tmp_path / "o2").exists()


def test_shipped_configs_load():
    from pathlib import Path

    from qfaap.cli.evaluate import EvalConfig
    from qfaap.cli.optimize_aqp import AQPConfig
    from qfaap.config import load_config

    top = Path(__file__).resolve().parents[2] / "configs"
    for cls, folder in ((AQPConfig, "aqp"), (EvalConfig, "eval")):
        files = sorted((top / folder).glob("*.yaml"))
        assert files
        for f in files:
            load_config(cls, f)
    assert load_config(AQPConfig, top / "aqp" / "paper.yaml") == AQPConfig()


def test_torchrun_two_processes_and_eval_agrees_with_validation(fixture_run, capsys):
    """Two gloo ranks share the validation set; ``qfaap eval`` on the saved patch gives the same Q-ACC."""
    import os
    import subprocess
    import sys

    base, root, ckpt = fixture_run
    out = base / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "-m", "qfaap", *_args(root, ckpt, out, "--epochs", "1", "--val-limit", "3")]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.count("epoch 1/1") == 1  # one log line, from rank 0
    row = _rows(out / "metrics.csv")[0]
    assert int(row["steps"]) == 4 and int(row["val_images"]) == 3  # 2 steps on each rank; 3 images in all
    ev = base / "ddp_eval"
    assert main(["eval", "--checkpoint", str(ckpt), "--patch", str(out / "patches" / "epoch_001.pt"),
                 "--dataset", "cornell", "--root", str(root), "--out", str(ev), "--limit", "3",
                 "--device", "cpu", "--no-noise", "--overlays", "0"]) == 0
    capsys.readouterr()
    rows = {r["method"]: r for r in _rows(ev / "results.csv")}
    assert float(rows["AQP"]["q_acc"]) == pytest.approx(float(row["q_acc"]), abs=1e-6)
    assert float(rows["AQP&PQGD"]["q_acc"]) == pytest.approx(float(row["q_acc_pqgd"]), abs=1e-6)


def test_short_run_on_a_trained_model_beats_a_noise_patch(tmp_path, capsys):
    """On a trained GG-CNN a few optimisation steps already lift Q-ACC far above uniform noise of the same size."""
    from helpers import train_tiny_ggcnn

    from qfaap.data.synthetic import write_toy_cornell
    from qfaap.models.checkpoint import save_checkpoint

    root = write_toy_cornell(tmp_path / "toy", 40, size=64, seed=0)
    ckpt = save_checkpoint(tmp_path / "trained.pt", train_tiny_ggcnn(root, input_size=S, steps=60))
    run = tmp_path / "aqp"
    assert main(["optimize-aqp", "--checkpoint", str(ckpt), "--dataset", "cornell", "--root", str(root),
                 "--out", str(run), "--epochs", "8", "--batch-size", "8", "--batches-per-epoch", "4",
                 "--val-limit", "4", "--pqgd-iters", "0", "--best-metric", "q_acc", "--device", "cpu"]) == 0
    assert "nan" not in capsys.readouterr().out  # no AQP&PQGD column to print with --pqgd-iters 0
    ev = tmp_path / "ev"
    assert main(["eval", "--checkpoint", str(ckpt), "--patch", str(run), "--dataset", "cornell", "--root", str(root),
                 "--out", str(ev), "--pqgd-iters", "1", "--device", "cpu", "--overlays", "0", "--no-progress"]) == 0
    capsys.readouterr()
    rows = {r["method"]: r for r in _rows(ev / "results.csv")}
    aqp, noise = float(rows["AQP"]["q_acc"]), float(rows["noise"]["q_acc"])
    # measured: AQP 40 %, noise 11 % (the clean image 19 %) on these 4 held-out images
    assert aqp >= noise + 0.2, (aqp, noise)
    assert aqp > float(rows["original"]["q_acc"]) + 0.1
    assert float(rows["AQP&PQGD"]["q_acc"]) >= aqp - 1e-9
