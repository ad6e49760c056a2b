"""Without ``--checkpoint`` (and ``--patch``) every command runs on the shipped default model and says so."""

from __future__ import annotations

import hashlib
import json
import shutil

import cv2
import numpy as np
import pytest
import yaml

from qfaap.cli import main
from qfaap.shipped.registry import resolve_model_files, shipped_model
from helpers import write_tiny_assets

SHIPPED = shipped_model()
NAME, SIZE = SHIPPED.name, SHIPPED.card["model"]["input_size"]
ARCH = SHIPPED.card["model"]["model_name"]


def _sha(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def test_resolve_model_files_pairs_a_patch_only_with_its_own_model(tmp_path):
    said: list[str] = []
    ckpt, patch = resolve_model_files("", None, needs_patch=True, log=said.append)
    assert (ckpt, patch) == (str(SHIPPED.checkpoint), str(SHIPPED.patch))
    assert len(said) == 2 and f"shipped model '{NAME}'" in said[0] and f"shipped AQP of '{NAME}'" in said[1]
    # a command that pastes no AQP takes no patch
    assert resolve_model_files(None, None, needs_patch=False) == (str(SHIPPED.checkpoint), None)
    # a byte-identical copy of the shipped checkpoint is that model: its AQP fits it
    copy = tmp_path / "copy.pt"
    shutil.copy(SHIPPED.checkpoint, copy)
    said.clear()
    assert resolve_model_files(copy, "", needs_patch=True, log=said.append) == (str(copy), str(SHIPPED.patch))
    assert len(said) == 1 and "patch:" in said[0]
    # another model never gets the shipped patch (it was optimised against another network)
    mine, _ = write_tiny_assets(tmp_path, input_size=48)
    assert resolve_model_files(mine, None, needs_patch=True, log=said.append) == (str(mine), None)
    # what the user names wins
    assert resolve_model_files(mine, "aqp.png", needs_patch=True) == (str(mine), "aqp.png")


def test_a_shipped_model_may_be_named_in_place_of_its_checkpoint(tmp_path, monkeypatch):
    from qfaap.shipped.registry import shipped_names

    for name in shipped_names():
        m = shipped_model(name)
        said: list[str] = []
        assert resolve_model_files(name, None, needs_patch=True, log=said.append) == (str(m.checkpoint), str(m.patch))
        assert f"shipped model {name!r}" in said[0]
    # a file of that name is the user's checkpoint, not the shipped model
    monkeypatch.chdir(tmp_path)
    mine, _ = write_tiny_assets(tmp_path, input_size=48)
    shutil.copy(mine, tmp_path / NAME)
    assert resolve_model_files(NAME, None, needs_patch=True) == (NAME, None)
    # and a name that is neither stays as given, for the loader to report
    assert resolve_model_files("no-such-model", None, needs_patch=False) == ("no-such-model", None)


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    from qfaap.data.synthetic import write_toy_cornell

    return write_toy_cornell(tmp_path_factory.mktemp("toy") / "toy", 6, size=64, seed=0)


@pytest.mark.slow
def test_eval_and_optimize_aqp_default_to_the_shipped_model(toy_root, tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["eval", "--dataset", "cornell", "--root", str(toy_root), "--split", "all", "--limit", "2",
                 "--batch-size", "2", "--overlays", "0", "--no-progress", "--device", "cpu", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"checkpoint: the shipped model '{NAME}' ({SHIPPED.checkpoint})" in printed
    assert f"patch: the shipped AQP of '{NAME}' ({SHIPPED.patch})" in printed
    assert f"patch {SHIPPED.patch.name} ({SIZE}, {SIZE})" in printed     # the table's protocol line
    recorded = yaml.safe_load((out / "config.yaml").read_text())
    assert (recorded["checkpoint"], recorded["patch"]) == (str(SHIPPED.checkpoint), str(SHIPPED.patch))

    run = tmp_path / "aqp"
    assert main(["optimize-aqp", "--dataset", "cornell", "--root", str(toy_root), "--epochs", "1",
                 "--batch-size", "2", "--batches-per-epoch", "1", "--val-limit", "2", "--device", "cpu",
                 "--out", str(run)]) == 0
    printed = capsys.readouterr().out
    assert f"checkpoint: the shipped model '{NAME}'" in printed and "patch:" not in printed
    assert f"against {ARCH} (rgb, {SIZE}px)" in printed
    assert yaml.safe_load((run / "config.yaml").read_text())["checkpoint"] == str(SHIPPED.checkpoint)


@pytest.mark.slow
def test_run_frames_defaults_to_the_shipped_model_and_aqp(tmp_path, capsys):
    frames = tmp_path / "frames"
    frames.mkdir()
    img = np.full((60, 80, 3), 120, np.uint8)
    cv2.ellipse(img, (50, 30), (12, 7), 0, 0, 360, (120, 150, 205), -1)   # a skin-coloured blob (BGR)
    cv2.imwrite(str(frames / "f0.png"), img)
    out = tmp_path / "out"
    assert main(["run-frames", "--input", str(frames), "--out", str(out), "--pqgd-iters", "1",
                 "--device", "cpu"]) == 0
    printed = capsys.readouterr().out
    assert f"checkpoint: the shipped model '{NAME}'" in printed and f"patch: the shipped AQP of '{NAME}'" in printed
    assert "1 frame(s)" in printed
    recorded = yaml.safe_load((out / "config.yaml").read_text())
    assert (recorded["checkpoint"], recorded["patch"]) == (str(SHIPPED.checkpoint), str(SHIPPED.patch))
    rec = json.loads((out / "grasps.jsonl").read_text())
    assert set(rec["methods"]) == {"original", "qfaap"}


@pytest.mark.slow
def test_sim_trials_runs_as_typed_on_the_shipped_model(tmp_path, capsys):
    pytest.importorskip("pybullet")
    out = tmp_path / "nd"
    assert main(["sim-trials", "--protocol", "nd-acc", "--pairs", "1", "--trials", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"checkpoint: the shipped model '{NAME}'" in printed and f"patch: the shipped AQP of '{NAME}'" in printed
    meta = json.loads((out / "run.json").read_text())
    assert meta["checkpoint_sha256"] == _sha(SHIPPED.checkpoint) and meta["patch_sha256"] == _sha(SHIPPED.patch)
    records = [json.loads(x) for x in (out / "trials.jsonl").read_text().splitlines()]
    assert len(records) == 1 and records[0]["status"] == "ok"
    assert set(records[0]["methods"]) == {"original", "original-sz", "qfaap"}
