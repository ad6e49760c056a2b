"""scripts/ship_model.py end to end on a tiny model: the card is read from the run folders its commands wrote."""

import csv
import json
import shlex
from pathlib import Path

import pytest
import torch

import qfaap.shipped.cards
import qfaap.shipped.registry
from qfaap.cli import build_parser, main
from qfaap.models import create_model, save_checkpoint
from qfaap.shipped.cards import card_markdown, card_mismatches, eval_o_acc, fill_argv
from qfaap.training.config import TrainConfig
from helpers import load_script, write_tiny_assets

pytest.importorskip("pybullet")

SIZE = 96

# the tiny model's "exact commands": $DATA and $RUNS stay symbolic, as in scripts/train_<name>.sh
TRAIN = ["make-dataset", "--kind", "clutter", "--n", "30", "--out", "$DATA/train", "--seed", "1", "--size", str(SIZE)]
TRAIN_MODEL = ["train-model", "--dataset", "ocid", "--model", "ggcnn", "--input-size", str(SIZE), "--epochs", "3",
               "--root", "$DATA/train", "--out", "$RUNS/train"]
TEST = ["make-dataset", "--kind", "clutter", "--n", "2", "--out", "$DATA/test", "--seed", "1000", "--size", str(SIZE),
        "--objects", "novel", "--no-progress"]
EVAL = ["eval", "--checkpoint", "{ckpt}", "--patch", "{png}", "--dataset", "ocid", "--root", "$DATA/test",
        "--split", "all", "--split-mode", "image", "--pqgd-iters", "1", "--mask-shape", "square", "--no-progress",
        "--out", "$RUNS/eval_square"]
TRIALS = ["sim-trials", "--protocol", "nd-acc", "--checkpoint", "{ckpt}", "--patch", "{png}", "--methods", "original",
          "qfaap", "--pairs", "1", "--trials", "1", "--pqgd-iters", "1", "--workers", "0", "--out", "$RUNS/nd"]
SHIP = ["--name", "tiny", "--commands", "{script}", "--runs", "$RUNS", "--checkpoint", "{ckpt}", "--patch", "{png}",
        "--eval", "$RUNS/eval_square", "--trials", "$RUNS/nd"]



def _script(commands: list[list[str]], ship: list[str]) -> str:
    def q(t: str) -> str:
        return f'"{t}"' if "$" in t else shlex.quote(t)

    lines = ["#!/usr/bin/env bash", "set -euo pipefail", "DATA=${DATA:-data}", "RUNS=${RUNS:-runs}"]
    lines += ["qfaap " + " ".join(map(q, c)) for c in commands]
    lines.append("python scripts/ship_model.py " + " ".join(map(q, ship)))
    return "\n".join(lines) + "\n"


def _real(argv: list[str], tmp: Path, **files: str) -> list[str]:
    return [t.replace("$DATA", str(tmp / "data")).replace("$RUNS", str(tmp / "runs")).format(**files) for t in argv]


@pytest.fixture
def shipped_world(tmp_path, monkeypatch):
    """Tiny assets with a training record, the test set, its eval and one trial, and an empty assets folder."""
    monkeypatch.setattr(qfaap.shipped.cards, "CHECK_SCENES", 1)
    ship = load_script("ship_model")
    monkeypatch.setattr(ship, "ASSETS", tmp_path / "assets")
    monkeypatch.setattr(qfaap.shipped.registry, "ASSETS", tmp_path / "assets")
    ckpt, png = write_tiny_assets(tmp_path, input_size=SIZE, patch_side=SIZE, channel_size=None)
    # give it the training record train-model writes: its config (TRAIN_MODEL resolved) and the selection figure
    model = create_model("ggcnn", in_channels=3, input_size=SIZE)
    model.load_state_dict(torch.load(ckpt, weights_only=True)["state_dict"])
    train_cfg = TrainConfig(dataset="ocid", model="ggcnn", input_size=SIZE, epochs=3,
                            root=str(tmp_path / "data" / "train"), out=str(tmp_path / "runs" / "train"))
    from dataclasses import asdict

    save_checkpoint(ckpt, model, train_config=asdict(train_cfg), metrics={"o_acc": 0.25, "epoch": 2, "val_images": 4},
                    optimizer={"state": {}}, rng={"seed": 0})
    files = {"ckpt": str(ckpt), "png": str(png), "script": str(tmp_path / "train_tiny.sh")}
    for argv in (TEST, EVAL, TRIALS):
        assert main(_real(argv, tmp_path, **files)) == 0, argv
    return ship, tmp_path, files


@pytest.mark.slow
def test_the_card_holds_what_the_run_folders_hold(shipped_world, capsys):
    ship, tmp, files = shipped_world
    script = Path(files["script"])
    script.write_text(_script([TRAIN, TRAIN_MODEL, TEST, EVAL, TRIALS], SHIP))
    assert ship.main(_real(SHIP, tmp, **files)) == 0
    folder = tmp / "assets" / "tiny"
    card = json.loads((folder / "card.json").read_text())

    # the weights are the measured ones, without optimiser or RNG state; the patch is copied byte for byte
    src = torch.load(files["ckpt"], weights_only=True)
    shipped = torch.load(folder / "model.pt", weights_only=True)
    assert "optimizer" not in shipped and "rng" not in shipped and "optimizer" in src
    assert all(torch.equal(shipped["state_dict"][k], v) for k, v in src["state_dict"].items())
    assert shipped["train_config"]["root"] == "train"
    assert (folder / "aqp.png").read_bytes() == Path(files["png"]).read_bytes()

    # the test set figure is the eval run's, read here with the csv module
    with open(tmp / "runs" / "eval_square" / "results.csv") as fh:
        original = next(r for r in csv.DictReader(fh) if r["method"] == "original")
    assert card["test"]["o_acc"] == pytest.approx(float(original["o_acc"]))
    assert card["test"]["images"] == int(original["images"]) == 2
    assert card["test"]["dataset"] == {"folder": "test", "kind": "clutter", "seed": 1000, "size": SIZE,
                                       "split": "novel", "hand_prob": 0.0, "scenes": 2}
    # the selection figure is the checkpoint's, labelled as such
    sel = card["training"]["selection"]
    assert (sel["o_acc"], sel["epoch"], sel["images"], sel["epochs"]) == (0.25, 2, 4, 3)
    assert card["training"]["run"] is None and card["training"]["dataset_folder"] == "train"

    # the trial counts are trials.jsonl's
    (rec,) = [json.loads(line) for line in (tmp / "runs" / "nd" / "trials.jsonl").read_text().splitlines()]
    (entry,) = card["trials"]
    assert entry["run"] == "nd" and entry["recorded"] == 1 and entry["units"] == 1
    for m in ("original", "qfaap"):
        want = int(rec["status"] == "ok" and rec["methods"][m]["label"] == "other")
        assert entry["overall"][m] == {"hits": want, "trials": int(rec["status"] == "ok")}

    # the check set, scored again here, gives the card's figure
    argv = fill_argv(card["check"]["argv"], data=str(tmp / "chk"), checkpoint=str(folder / "model.pt"),
                     patch=str(folder / "aqp.png"), out=str(tmp / "chk-eval"))
    assert [a[0] for a in argv] == ["make-dataset", "eval"] and argv[0][argv[0].index("--n") + 1] == "1"
    for a in argv:
        assert main(a) == 0
    assert eval_o_acc(tmp / "chk-eval") == (card["check"]["o_acc"], card["check"]["images"])

    assert card_mismatches(card, tmp, build_parser()) == []
    assert (folder / "README.md").read_text() == card_markdown(card)
    assert card["commands"] == script.read_text()

    # --update-check recomputes only the check figure
    broken = dict(card, check=dict(card["check"], o_acc=2.0))
    (folder / "card.json").write_text(json.dumps(broken))
    assert ship.main(["--name", "tiny", "--update-check"]) == 0
    again = json.loads((folder / "card.json").read_text())
    assert again == card

    # --drop-trials removes only the trial tables (and replaces the note); the card still matches its commands
    assert ship.main(["--name", "tiny", "--drop-trials", "--note", "Trials: see the results."]) == 0
    dropped = json.loads((folder / "card.json").read_text())
    # (no docs/results/tiny/ in the repository: nothing to point to)
    assert dropped == dict(card, trials=[], trials_elsewhere=None, note="Trials: see the results.")
    readme = (folder / "README.md").read_text()
    assert readme == card_markdown(dropped) and "None in this card." in readme and "### nd-acc" not in readme
    assert "Trials: see the results." in readme
    assert "are in `docs/results/tiny/`" in card_markdown(dict(dropped, trials_elsewhere="docs/results/tiny/"))
    assert card_mismatches(dropped, tmp, build_parser()) == []


@pytest.mark.slow
def test_real_image_sets_are_scored_under_both_protocols_by_the_cards_command(shipped_world):
    from qfaap.data.synthetic import write_toy_cornell

    ship, tmp, files = shipped_world
    cornell = write_toy_cornell(tmp / "data" / "cornell", 3, size=SIZE + 32, seed=1)
    with_real = SHIP + ["--real", "toy=$DATA/cornell"]
    Path(files["script"]).write_text(_script([TRAIN, TRAIN_MODEL, TEST, EVAL, TRIALS], with_real))
    assert ship.main(_real(with_real, tmp, **files)) == 0
    folder = tmp / "assets" / "tiny"
    card = json.loads((folder / "card.json").read_text())
    assert [(e["label"], e["protocol"], e["images"], e["first"], e["last"], e["folder"]) for e in card["real"]] == [
        ("toy", p, 3, "pcd0100", "pcd0102", "cornell") for p in ("exact", "reference")]
    for e in card["real"]:
        out = tmp / f"again-{e['protocol']}"
        (argv,) = fill_argv([e["argv"]], root=str(cornell), checkpoint=str(folder / "model.pt"),
                            patch=str(folder / "aqp.png"), out=str(out))
        assert argv[argv.index("--o-acc-protocol") + 1] == e["protocol"]
        assert main(argv) == 0
        assert eval_o_acc(out) == (e["o_acc"], e["images"])
    readme = (folder / "README.md").read_text()
    assert readme == card_markdown(card) and "| toy (`cornell`, pcd0100-pcd0102) | 3 |" in readme

    # --update-real re-scores the sets its commands name, and refuses a set they do not
    (folder / "card.json").write_text(json.dumps(dict(card, real=[dict(e, o_acc=2.0) for e in card["real"]])))
    assert ship.main(["--name", "tiny", "--update-real", "--real", f"toy={cornell}"]) == 0
    assert json.loads((folder / "card.json").read_text()) == card
    before = (folder / "card.json").read_text()
    assert ship.main(["--name", "tiny", "--update-real", "--real", f"other={cornell}"]) == 2
    assert ship.main(["--name", "tiny", "--update-real", "--real", f"toy={tmp / 'nowhere'}"]) == 2
    assert (folder / "card.json").read_text() == before


@pytest.mark.slow
def test_a_card_its_runs_or_commands_do_not_support_is_refused(shipped_world, capsys):
    ship, tmp, files = shipped_world
    script = Path(files["script"])
    # the commands do not write the eval run the card would cite
    script.write_text(_script([TRAIN, TRAIN_MODEL, TEST, TRIALS], SHIP))
    assert ship.main(_real(SHIP, tmp, **files)) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "cites run folder 'eval_square'" in err
    # the commands train for another number of epochs than the checkpoint records
    other_train = [t if t != "3" else "4" for t in TRAIN_MODEL]
    script.write_text(_script([TRAIN, other_train, TEST, EVAL, TRIALS], SHIP))
    assert ship.main(_real(SHIP, tmp, **files)) == 2
    assert "epochs = 3, its command gives 4" in capsys.readouterr().err
    # the runs measured another checkpoint than the one being shipped
    script.write_text(_script([TRAIN, TRAIN_MODEL, TEST, EVAL, TRIALS], SHIP))
    torch.manual_seed(1)
    other = tmp / "other.pt"
    save_checkpoint(other, create_model("ggcnn", in_channels=3, input_size=SIZE))
    assert ship.main(_real(SHIP, tmp, **dict(files, ckpt=str(other)))) == 2
    assert "measured another checkpoint" in capsys.readouterr().err
    assert not (tmp / "assets" / "tiny").exists()
    # --update-check of a name that is not shipped lists the shipped ones
    assert ship.main(["--name", "nope", "--update-check"]) == 2
    assert "unknown shipped model 'nope'" in capsys.readouterr().err


def test_shipping_keeps_every_key_a_model_checkpoint_describes_its_model_by():
    """The shipped model.pt is the training checkpoint cut down to KEEP: a key left out (depth_kind once) would
    ship a model that loads and reads its input otherwise than it was measured."""
    from qfaap.models.checkpoint import checkpoint_dict

    ship = load_script("ship_model")
    model = create_model("ggcnn", modality="rgbd", depth_kind="height", input_size=48)
    assert set(checkpoint_dict(model)) <= set(ship.KEEP)
    card = {"name": "x", "model": {"model_name": "ggcnn", "modality": "rgbd", "input_size": 48, "parameters": 1,
                                   "depth_kind": "height"}}
    assert "(rgbd, height depth, 48 px)" in card_markdown(card).splitlines()[0]
