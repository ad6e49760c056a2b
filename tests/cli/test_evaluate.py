"""``qfaap eval`` on a toy dataset: the printed table, the files, hand masks, the epoch sweep."""

from __future__ import annotations

import csv

import cv2
import pytest
import torch

from qfaap.cli import main

pytestmark = pytest.mark.slow

S = 48


@pytest.fixture(scope="module")
def aqp_run(tmp_path_factory):
    from qfaap.data.synthetic import write_toy_cornell
    from qfaap.models import create_model
    from qfaap.models.checkpoint import save_checkpoint

    base = tmp_path_factory.mktemp("eval")
    root = write_toy_cornell(base / "toy", 40, size=64, seed=1)
    torch.manual_seed(0)
    # the training config names the dataset: eval and optimize-aqp default to it (and to its split)
    ckpt = save_checkpoint(base / "ggcnn.pt", create_model("ggcnn", 3, channel_size=8, input_size=S),
                           train_config={"dataset": "cornell", "root": str(root), "split_mode": "image",
                                         "split_ratio": 0.9, "split_seed": 123})
    run = base / "aqp"
    assert main(["optimize-aqp", "--checkpoint", str(ckpt), "--dataset", "cornell", "--root", str(root),
                 "--out", str(run), "--epochs", "2", "--batch-size", "4", "--batches-per-epoch", "2",
                 "--val-limit", "4", "--device", "cpu"]) == 0
    return base, root, ckpt, run


def _eval(root, ckpt, patch, out, *extra):
    return ["eval", "--checkpoint", str(ckpt), "--patch", str(patch), "--dataset", "cornell", "--root", str(root),
            "--out", str(out), "--batch-size", "3", "--device", "cpu", "--overlays", "2", *extra]


def test_prints_table_and_writes_results(aqp_run, capsys):
    base, root, ckpt, run = aqp_run
    out = base / "ev"
    assert main(_eval(root, ckpt, run / "aqp_best.png", out, "--pqgd-iters", "1", "3")) == 0
    text = capsys.readouterr().out
    assert ", fp32, torch " in text.splitlines()[0]   # the header line names the precision that ran
    assert "precision: fp32" in (out / "config.yaml").read_text()
    for name in ("| Method", "O-ACC (%)", "Q-ACC (%)", "Q-ACC-raw (%)", "Speed (s/image)", "Ring max Q (8 px)",
                 "| original",
                 "| noise ", "| noise&PQGD (N=1)", "| AQP ", "| AQP&PQGD (N=1)", "| AQP&PQGD (N=3)",
                 "Iteration Number N"):
        assert name in text, name
    with open(out / "results.csv", newline="") as fh:
        rows = {r["method"]: r for r in csv.DictReader(fh)}
    assert set(rows) == {"original", "noise", "noise&PQGD (N=1)", "AQP", "AQP&PQGD (N=1)", "AQP&PQGD (N=3)"}
    for r in rows.values():
        assert 0 <= float(r["q_acc"]) <= 1 and 0 <= float(r["q_acc_raw"]) <= 1
        assert float(r["seconds_per_image"]) > 0 and int(r["images"]) == 4
        assert r["o_acc"] == rows["original"]["o_acc"]
        assert float(r["ring_max_q"]) == float(r["ring_max_q"])  # a number, not NaN
    # PQGD raises (or keeps) the mean normalised quality fraction of the same patch in the same places
    assert float(rows["AQP&PQGD (N=3)"]["q_acc"]) >= float(rows["AQP"]["q_acc"]) - 1e-9
    for name in ("results.md", "table7.csv", "table7.md", "heatmap_iters.png", "overlays.png"):
        assert (out / name).is_file(), name
    assert cv2.imread(str(out / "overlays.png")).shape[0] > 2 * 100


def test_hand_masks_run_folder_patch_and_epoch_sweep(aqp_run, capsys):
    base, root, ckpt, run = aqp_run
    out = base / "ev_hand"
    args = _eval(root, ckpt, run, out, "--mask-shape", "hand", "--no-noise", "--sweep-epochs", "--pqgd-iters", "2")
    i = args.index("--dataset")
    del args[i:i + 4]  # no --dataset / --root: the checkpoint's training data
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "on cornell val split (image-wise, seed 123)" in text
    assert "hand masks" in text and "| AQP&PQGD " in text and "noise" not in text.split("\n\n")[1]
    with open(out / "heatmap_epochs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1 and set(rows[0]) == {"pqgd_iters", "epoch_1", "epoch_2"}
    assert (out / "heatmap_epochs.png").is_file()


def test_eval_bad_inputs(aqp_run, tmp_path, capsys):
    base, root, ckpt, run = aqp_run
    assert main(_eval(root, ckpt, tmp_path / "nope.png", tmp_path / "o")) == 2
    assert main(_eval(root, ckpt, run / "aqp_best.png", tmp_path / "o", "--pqgd-iters", "-1")) == 2
    err = capsys.readouterr().err
    assert "nope.png" in err and "--pqgd-iters" in err
    assert len(err.strip().splitlines()) == 2  # one line each


def test_eval_converts_an_rgba_patch_of_another_size_with_a_warning(aqp_run, tmp_path, capsys):
    import numpy as np

    base, root, ckpt, run = aqp_run
    rgba = np.random.default_rng(0).integers(0, 256, (20, 20, 4), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "rgba.png"), rgba)
    with pytest.warns(UserWarning) as rec:
        assert main(_eval(root, ckpt, tmp_path / "rgba.png", tmp_path / "o", "--limit", "2", "--no-noise",
                          "--overlays", "0", "--pqgd-iters", "0")) == 0
    text = " ".join(str(w.message) for w in rec)
    assert "alpha channel dropped" in text and f"resized to {S}×{S}" in text
    assert f"({S}, {S})" in capsys.readouterr().out  # the table names the converted patch side


def test_rgbd_checkpoint_on_data_without_depth_is_one_line(tmp_path, capsys):
    from qfaap.data.synthetic import write_toy_cornell
    from qfaap.models import create_model
    from qfaap.models.checkpoint import save_checkpoint

    root = write_toy_cornell(tmp_path / "toy", 10, size=64, seed=0)
    for f in root.rglob("*d.tiff"):
        f.unlink()
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "rgbd.pt", create_model("ggcnn", 4, channel_size=8, input_size=S))
    from helpers import write_tiny_assets

    _, patch = write_tiny_assets(tmp_path, input_size=S, patch_side=S)
    assert main(_eval(root, ckpt, patch, tmp_path / "o")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and len(err.splitlines()) == 1
    assert "rgbd.pt" in err and "depth" in err
    assert not (tmp_path / "o").exists()  # refused before any run folder


def test_an_own_checkpoint_without_a_patch_gets_the_original_rows(aqp_run, tmp_path, capsys):
    base, root, ckpt, run = aqp_run
    argv = ["eval", "--checkpoint", str(ckpt), "--dataset", "cornell", "--root", str(root), "--batch-size", "3",
            "--device", "cpu", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 0
    text = capsys.readouterr().out
    assert "no AQP" in text and "O-ACC protocol exact" in text
    with open(tmp_path / "o" / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["method"] for r in rows] == ["original"]
    assert 0 <= float(rows[0]["o_acc"]) <= 1 and 0 <= float(rows[0]["q_acc"]) <= 1   # its Q-ACC baseline
    # the same masks as a run with the AQP: the original row's Q-ACC is the same number
    assert main(_eval(root, ckpt, run / "aqp_best.png", tmp_path / "p", "--overlays", "0")) == 0
    with open(tmp_path / "p" / "results.csv", newline="") as fh:
        with_aqp = {r["method"]: r for r in csv.DictReader(fh)}
    assert with_aqp["original"]["q_acc"] == rows[0]["q_acc"]
    assert main([*argv, "--out", str(tmp_path / "r"), "--o-acc-protocol", "reference"]) == 0
    assert "O-ACC protocol reference" in capsys.readouterr().out


def test_pqgd_iters_0_adds_no_row_that_repeats_the_aqp_row(aqp_run, tmp_path):
    base, root, ckpt, run = aqp_run
    assert main(_eval(root, ckpt, run / "aqp_best.png", tmp_path / "o", "--pqgd-iters", "0", "2",
                      "--overlays", "0")) == 0
    with open(tmp_path / "o" / "results.csv", newline="") as fh:
        names = [r["method"] for r in csv.DictReader(fh)]
    assert names == ["original", "noise", "noise&PQGD", "AQP", "AQP&PQGD"]
    with open(tmp_path / "o" / "table7.csv", newline="") as fh:
        assert [r["pqgd_iters"] for r in csv.DictReader(fh)] == ["0", "2"]
