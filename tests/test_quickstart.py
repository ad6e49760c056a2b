import json

import pytest

from qfaap.cli import main
from qfaap.errors import ConfigError
from qfaap.quickstart import DEFAULT_CARD, DEFAULT_CHECKPOINT, DEFAULT_PATCH, QuickstartConfig, run_quickstart
from helpers import write_tiny_assets


@pytest.fixture
def tiny_assets(tmp_path):
    return write_tiny_assets(tmp_path, input_size=96, patch_side=96, channel_size=None)


def test_bad_counts_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="--trials must be at least 1"):
        run_quickstart(QuickstartConfig(out=str(tmp_path / "q"), trials=0))
    with pytest.raises(ConfigError, match="checkpoint not found: .*nope.pt"):
        run_quickstart(QuickstartConfig(out=str(tmp_path / "q"), checkpoint=str(tmp_path / "nope.pt")))


def test_shipped_assets_exist_are_small_and_safe_to_load():
    from qfaap.aqp import load_patch
    from qfaap.models.checkpoint import load_checkpoint

    if not DEFAULT_CHECKPOINT.is_file():
        pytest.skip("no shipped assets in this checkout")
    total = sum(p.stat().st_size for p in (DEFAULT_CHECKPOINT, DEFAULT_PATCH, DEFAULT_CARD))
    assert total < 10 * 2**20
    model, info = load_checkpoint(DEFAULT_CHECKPOINT)  # weights_only=True inside
    patch = load_patch(DEFAULT_PATCH)
    assert patch.shape == (3, model.input_size, model.input_size)
    card = json.loads(DEFAULT_CARD.read_text())
    assert {"commands", "metrics"} <= set(card)


@pytest.mark.slow
def test_quickstart_end_to_end_on_user_assets(tiny_assets, tmp_path, capsys):
    ckpt, png = tiny_assets
    out = tmp_path / "qs"
    argv = ["quickstart", "--checkpoint", str(ckpt), "--patch", str(png), "--out", str(out),
            "--test-scenes", "2", "--pairs", "1", "--scenes", "1", "--trials", "1",
            "--methods", "original", "qfaap", "--pqgd-iters", "1", "--save-frames", "1", "--workers", "0",
            "--no-progress"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "AQP&PQGD" in printed and "ND-ACC" in printed and "CH-Rate" in printed
    report = (out / "report.md").read_text()
    for section in ("square masks", "hand masks", "ND-ACC", "CH-Rate"):
        assert section in report
    assert (out / "eval-square" / "results.csv").is_file()
    assert len((out / "nd-acc" / "trials.jsonl").read_text().splitlines()) == 1
    assert list((out / "nd-acc" / "frames").glob("*.png"))
    # the trials zero an 8 px band around the hand by default, and the report says so
    assert json.loads((out / "nd-acc" / "run.json").read_text())["policy"]["safety_margin_px"] == 8
    # every stage ran and recorded the precision the quickstart resolved (auto -> fp32 in the tests)
    assert json.loads((out / "nd-acc" / "run.json").read_text())["precision"] == "fp32"
    for folder in (out, out / "eval-square", out / "nd-acc"):
        assert "precision: fp32" in (folder / "config.yaml").read_text(), folder
    assert "network precision fp32" in report
    assert "a band of 8 px around it" in report
    # Figures referenced by the report exist.
    for line in report.splitlines():
        if line.startswith("!["):
            assert (out / line.split("(")[1].rstrip(")")).is_file()
    # A second run with the same folder resumes: no trial is repeated.
    assert main(argv) == 0
    assert len((out / "nd-acc" / "trials.jsonl").read_text().splitlines()) == 1


@pytest.mark.slow
def test_quickstart_from_scratch_runs_the_whole_chain_and_resumes(tmp_path, capsys):
    out = tmp_path / "scratch"
    argv = ["quickstart", "--from-scratch", "--out", str(out), "--train-scenes", "6", "--train-epochs", "1",
            "--train-batches", "2", "--aqp-epochs", "1", "--aqp-batches", "2", "--test-scenes", "2",
            "--pairs", "1", "--scenes", "1", "--trials", "1", "--methods", "original", "qfaap",
            "--pqgd-iters", "1", "--workers", "0", "--no-progress"]
    assert main(argv) == 0
    for path in ("train/best.pt", "train/done", "aqp/aqp_best.png", "aqp/done", "report.md"):
        assert (out / path).is_file(), path
    assert f"Assets: trained from scratch in {out}" in (out / "report.md").read_text()
    stamp = (out / "train" / "best.pt").stat().st_mtime_ns
    capsys.readouterr()
    assert main(argv) == 0           # finished stages are skipped, not redone
    assert (out / "train" / "best.pt").stat().st_mtime_ns == stamp
    assert "training ggcnn" not in capsys.readouterr().out
