import json

import pytest

from qfaap.cli import main
from qfaap.errors import ConfigError
from qfaap.fileio import sha256_file
from qfaap.quickstart import QuickstartConfig, resolve_assets, run_quickstart
from qfaap.shipped.registry import shipped_model, shipped_names
from helpers import write_tiny_assets


@pytest.fixture
def tiny_assets(tmp_path):
    return write_tiny_assets(tmp_path, input_size=96, patch_side=96, channel_size=None)


def test_bad_counts_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="--trials must be at least 1"):
        run_quickstart(QuickstartConfig(out=str(tmp_path / "q"), trials=0))
    with pytest.raises(ConfigError, match="checkpoint not found: .*nope.pt"):
        run_quickstart(QuickstartConfig(out=str(tmp_path / "q"), checkpoint=str(tmp_path / "nope.pt")))
    with pytest.raises(ConfigError, match="patch not found: .*nope.png"):
        run_quickstart(QuickstartConfig(out=str(tmp_path / "q"), patch=str(tmp_path / "nope.png")))
    assert not (tmp_path / "q").exists()     # a missing file is an error before any work


def test_own_checkpoint_without_patch_is_refused_before_any_work(tiny_assets, tmp_path, capsys):
    ckpt, _ = tiny_assets
    out = tmp_path / "qs"
    assert main(["quickstart", "--checkpoint", str(ckpt), "--out", str(out), "--no-progress"]) == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [
        f"error: --checkpoint {ckpt} is not a shipped model: name its AQP with --patch (an AQP is optimised "
        "against one network), or use --from-scratch"]
    assert not out.exists() and "rendering" not in captured.out   # no run folder, no test set
    # --model names a shipped model, but the checkpoint is still the user's: its AQP is still needed
    with pytest.raises(ConfigError, match="is not a shipped model"):
        resolve_assets(QuickstartConfig(model="ggcnn", checkpoint=str(ckpt)))


def test_own_checkpoint_with_its_patch_is_used_as_given(tiny_assets):
    ckpt, png = tiny_assets
    assert resolve_assets(QuickstartConfig(checkpoint=str(ckpt), patch=str(png))) == \
        (ckpt, png, {"source": "user-supplied"})


@pytest.mark.parametrize("name", shipped_names())
def test_a_shipped_checkpoint_without_patch_keeps_its_own_aqp(name, tmp_path):
    import shutil

    m = shipped_model(name)
    checkpoint, patch, card = resolve_assets(QuickstartConfig(checkpoint=str(m.checkpoint)))
    assert (checkpoint, patch) == (m.checkpoint, m.patch) and card == {"source": "user-supplied"}
    # a byte-identical copy is that model too, whatever --model says
    copy = shutil.copy(m.checkpoint, tmp_path / "copy.pt")
    other = next((n for n in shipped_names() if n != name), name)
    assert resolve_assets(QuickstartConfig(model=other, checkpoint=str(copy)))[:2] == (copy, m.patch)


@pytest.mark.parametrize("name", shipped_names())
def test_shipped_assets_are_small_safe_to_load_and_what_their_card_says(name):
    from qfaap.attack.patch import load_patch
    from qfaap.models.checkpoint import load_checkpoint, read_checkpoint
    from qfaap.shipped.cards import CHECK_SCENES, check_argv, weights_sha256

    m = shipped_model(name)
    total = sum(p.stat().st_size for p in m.folder.iterdir())
    assert total < 10 * 2**20
    model, info = load_checkpoint(m.checkpoint)  # weights_only=True inside
    assert "optimizer" not in read_checkpoint(m.checkpoint) and "rng" not in info   # weights only
    patch = load_patch(m.patch)
    assert patch.shape == (3, model.input_size, model.input_size)
    card = m.card
    # the model the card describes is the one in model.pt
    assert card["model"]["model_name"] == model.model_name == info["model_name"]
    assert card["model"]["modality"] == model.modality
    assert card["model"]["input_size"] == model.input_size
    assert card["model"]["parameters"] == sum(p.numel() for p in model.parameters())
    assert card["model"]["model_kwargs"] == info["model_kwargs"]
    # its training record and selection figure are the checkpoint's own
    assert card["training"]["config"]["model"] == model.model_name
    assert card["training"]["config"]["epochs"] == info["train_config"]["epochs"]
    assert card["training"]["dataset_folder"] == info["train_config"]["root"]
    sel = card["training"]["selection"]
    assert sel["o_acc"] == pytest.approx(info["metrics"]["o_acc"], abs=1e-4)
    assert (sel["epoch"], sel["images"]) == (info["metrics"]["epoch"], info["metrics"]["val_images"])
    # the test set was rendered at the model's size, and the check set is its first scenes
    assert card["test"]["dataset"]["size"] == model.input_size
    assert card["check"]["argv"] == check_argv(model.input_size, card["test"]["dataset"]["seed"])
    assert 1 <= card["check"]["images"] <= CHECK_SCENES   # a scene whose objects were all pruned is not scored
    # every eval and trial run measured the checkpoint the card names, which holds model.pt's weights
    files = card["files"]
    assert weights_sha256(read_checkpoint(m.checkpoint)["state_dict"]) == files["weights_sha256"]
    assert sha256_file(m.patch) == files["patch_sha256"]
    for entry in card["eval"] + card["trials"]:
        assert entry["checkpoint_sha256"] == files["measured_checkpoint_sha256"], entry["run"]
        assert entry["patch_sha256"] in (None, files["patch_sha256"]), entry["run"]
    # the eval rows are one table per mask shape, each with the noise control and the AQP rows
    for entry in card["eval"]:
        methods = [r["method"] for r in entry["rows"]]
        assert methods[0] == "original" and "noise" in methods and "AQP" in methods
        assert {r["mask_shape"] for r in entry["rows"]} == {entry["mask_shape"]}
        assert {int(r["images"]) for r in entry["rows"]} == {entry["images"]}
    # trial counts: each method's overall hits over all counted trials
    for entry in card["trials"]:
        assert set(entry["overall"]) == set(entry["methods"])
        assert all(v["trials"] <= entry["recorded"] for v in entry["overall"].values())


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
    # the recommended policy ran on the same trials, as one more method (row) of both protocols' tables
    for protocol in ("nd-acc", "ch-rate"):
        meta = json.loads((out / protocol / "run.json").read_text())
        assert meta["methods"][-1] == "recommended" and "3D" in meta["method_descriptions"]["recommended"]
        table = (out / protocol / "table.md").read_text()
        assert "| Original " in table and "| QFAAP " in table and "| Recommended " in table
    assert "The row Recommended is the policy this library recommends" in report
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


@pytest.mark.slow
def test_quickstart_on_the_shipped_model_with_small_budgets(tmp_path, capsys):
    from qfaap.shipped.cards import headline

    m = shipped_model("ggcnn")
    out = tmp_path / "qs"
    argv = ["quickstart", "--model", "ggcnn", "--out", str(out), "--test-scenes", "1", "--pairs", "1",
            "--scenes", "1", "--trials", "1", "--methods", "original", "qfaap", "--pqgd-iters", "1",
            "--save-frames", "0", "--workers", "0", "--no-progress"]
    assert main(argv) == 0
    capsys.readouterr()
    # the trials ran on the shipped files, byte for byte
    for protocol in ("nd-acc", "ch-rate"):
        run = json.loads((out / protocol / "run.json").read_text())
        assert run["checkpoint_sha256"] == sha256_file(m.checkpoint)
        assert run["patch_sha256"] == sha256_file(m.patch)
        assert len((out / protocol / "trials.jsonl").read_text().splitlines()) == 1
    # the test set was rendered at the shipped model's size, of novel objects
    manifest = json.loads((out / "test-data" / "qfaap_sim_dataset.json").read_text())
    assert (manifest["size"], manifest["split"]) == (m.card["model"]["input_size"], "novel")
    report = (out / "report.md").read_text()
    assert "Assets: shipped model `ggcnn` (qfaap/shipped/assets/ggcnn/README.md)." in report
    assert headline(m.card) in report and "novel-object test set" in headline(m.card)
    assert f"Model `{m.checkpoint}`, AQP `{m.patch}`" in report
