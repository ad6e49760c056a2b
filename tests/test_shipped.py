"""The shipped models: lookup by name, cards that match their commands, and a re-evaluation of each card."""

import copy
import re
from pathlib import Path

import pytest

from qfaap.cli import build_parser, main
from qfaap.errors import ConfigError
from qfaap.quickstart import QuickstartConfig, resolve_assets
from qfaap.shipped.cards import (LAST_EPOCH_LABEL, SELECTION_LABEL, STORED_LABEL, card_markdown, card_mismatches,
                                 eval_o_acc, fill_argv, headline, selection_label)
from qfaap.shipped.registry import ASSETS, DEFAULT_MODEL, shipped_model, shipped_names

REPO = Path(__file__).resolve().parents[1]
SHIPPED = shipped_names()


def test_the_default_and_ggcnn_resolve_to_existing_assets():
    assert DEFAULT_MODEL in SHIPPED and "ggcnn" in SHIPPED
    for name in (None, "ggcnn"):
        m = shipped_model(name)
        assert m.name == (name or DEFAULT_MODEL)
        assert m.checkpoint == ASSETS / m.name / "model.pt" and m.checkpoint.is_file()
        assert m.patch == ASSETS / m.name / "aqp.png" and m.patch.is_file()
        assert m.card["name"] == m.name and m.readme.is_file()
    # what `qfaap quickstart [--model ggcnn]` runs on
    for argv, name in ((["quickstart"], DEFAULT_MODEL), (["quickstart", "--model", "ggcnn"], "ggcnn")):
        from qfaap.config import config_from_args

        cfg = config_from_args(QuickstartConfig, build_parser().parse_args(argv))
        checkpoint, patch, card = resolve_assets(cfg)
        assert (checkpoint, patch) == (ASSETS / name / "model.pt", ASSETS / name / "aqp.png")
        assert card["source"] == f"shipped model `{name}` (qfaap/shipped/assets/{name}/README.md)"


def test_user_files_replace_the_shipped_ones_one_by_one(tmp_path):
    cfg = QuickstartConfig(model="ggcnn", patch=str(tmp_path / "mine.png"))
    checkpoint, patch, card = resolve_assets(cfg)
    assert checkpoint == ASSETS / "ggcnn" / "model.pt" and patch == tmp_path / "mine.png"
    assert card == {"source": "user-supplied"}


@pytest.mark.parametrize("name", ["nope", "", "../ggcnn", "ggcnn/model.pt", "GGCNN"])
def test_a_bad_name_is_a_one_line_error_listing_the_shipped_ones(name):
    with pytest.raises(ConfigError) as err:
        shipped_model(name)
    msg = str(err.value)
    assert "\n" not in msg and f"unknown shipped model {name!r}" in msg
    assert all(n in msg for n in SHIPPED) and f"default {DEFAULT_MODEL}" in msg


def test_quickstart_with_a_bad_model_exits_2_before_any_work(tmp_path, capsys):
    out = tmp_path / "qs"
    assert main(["quickstart", "--model", "nope", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: unknown shipped model 'nope'")
    assert all(n in err for n in SHIPPED)
    assert not out.exists()
    assert main(["quickstart", "--model", "ggcnn", "--from-scratch", "--out", str(out)]) == 2
    assert "--from-scratch trains its own" in capsys.readouterr().err


def _runs_written_by(commands: str) -> set[str]:
    """Run folders the script writes, found by a plain regex (independent of qfaap.shipped.cards' parser)."""
    joined = commands.replace("\\\n", " ")
    return set(re.findall(r'--out\s+"\$RUNS/([^"]+)"', joined))


@pytest.mark.parametrize("name", SHIPPED)
def test_every_run_folder_the_card_cites_is_written_by_its_commands(name):
    card = shipped_model(name).card
    assert (REPO / card["commands_file"]).is_file()
    cited = [e["run"] for e in card["eval"] + card["trials"]]
    cited += [x for x in (card["training"]["run"], card["aqp"]["run"]) if x]
    assert cited, "the card cites no run at all"
    assert set(cited) <= _runs_written_by(card["commands"])
    assert card_mismatches(card, REPO, build_parser()) == []


def test_card_mismatches_catches_what_the_commands_do_not_make():
    card = shipped_model("ggcnn").card
    assert card["eval"], "ggcnn's card holds the test-set eval runs"

    def problems(edit) -> str:
        c = copy.deepcopy(card)
        edit(c)
        return " | ".join(card_mismatches(c, REPO, build_parser()))

    # the folder names of the old card (issue 15), not written by its commands
    assert "'eval_final_square'" in problems(lambda c: c["eval"][0].update(run="eval_final_square"))
    assert "mask_shape" in problems(lambda c: c["eval"][0].update(mask_shape="hand" if c["eval"][0]["mask_shape"]
                                                                  == "square" else "square"))
    assert "dataset seed" in problems(lambda c: c["eval"][0]["dataset"].update(seed=7))
    assert "dataset scenes" in problems(lambda c: c["eval"][0]["dataset"].update(scenes=16))
    assert "epochs" in problems(lambda c: c["training"]["config"].update(epochs=21))
    assert "dataset folder" in problems(lambda c: c["training"].update(dataset_folder="train_ggcnn"))
    # a mix source is recorded by its folder name, as the main dataset is; its repeat must agree
    mixed = "--config configs/train/default_sim.yaml --mix cornell:\"$DATA/real_0100\":24"

    def with_mix(recorded):
        def edit(c):
            c["commands"] = c["commands"].replace("--config configs/train/default_sim.yaml", mixed, 1)
            c["training"]["config"]["mix"] = recorded
        return edit
    assert problems(with_mix(["cornell:data/sim/real_0100:24"])) == ""
    assert problems(with_mix(["cornell:real_0100:24"])) == ""
    assert "mix" in problems(with_mix(["cornell:data/sim/real_0100:8"]))
    assert "mix" in problems(with_mix([]))
    fake = {"run": "nd_acc/margin8", "protocol": "nd-acc",
            "methods": ["original", "original-sz", "qfaap", "noise-sz", "adjacent-sz", "qfaap-adjacent-sz"],
            "units": 10, "trials": 10, "pqgd_iters": 5, "safety_margin_px": 3, "min_quality": 0.2, "seed": 0,
            "segmenter": "sim", "recorded": 100}
    # the shipped commands run no sim-trials (the tables live in docs/results/): a cited trial run is refused
    assert "no `qfaap sim-trials" in problems(lambda c: c["trials"].append(dict(fake, safety_margin_px=8)))
    trials_cmd = ("qfaap sim-trials --protocol nd-acc --checkpoint x.pt --patch x.png --methods "
                  + " ".join(fake["methods"]) + " --pairs 10 --trials 10 --pqgd-iters 5 --safety-margin-px 8"
                  + ' --seed 0 --out "$RUNS/nd_acc/margin8"\n')

    def with_trials(entry):   # the commands run that sim-trials and pass its folder to ship_model.py
        def edit(c):
            c["commands"] = (c["commands"] + trials_cmd).replace(
                '--eval "$RUNS/eval_square"', '--trials "$RUNS/nd_acc/margin8" --eval "$RUNS/eval_square"')
            c["trials"].append(entry)
        return edit
    assert problems(with_trials(dict(fake, safety_margin_px=8))) == ""
    assert "safety_margin_px" in problems(with_trials(dict(fake)))
    assert "5 units" in problems(with_trials(dict(fake, safety_margin_px=8, units=5)))
    assert "ship_model.py" in problems(lambda c: c.update(name="other"))
    assert problems(lambda c: None) == ""

    # precision "auto" resolves per machine: any recorded precision matches it, an explicit one must agree
    assert problems(lambda c: c["training"]["config"].update(precision="fp32")) == ""

    def explicit_bf16(c):
        c["commands"] = c["commands"].replace("--config configs/train/default_sim.yaml",
                                              "--config configs/train/default_sim.yaml --precision bf16")
        c["training"]["config"].update(precision="fp32")
    assert "precision = 'fp32', its command gives 'bf16'" in problems(explicit_bf16)
    # optimize-aqp without split flags takes the checkpoint's: the card's AQP split must be the training one
    split = card["training"]["config"]["split_mode"]
    aqp = {"run": "aqp", "config": {"split_mode": split, "split_seed": card["training"]["config"]["split_seed"],
                                    "epochs": 10, "batches_per_epoch": 30}}
    assert problems(lambda c: c.update(aqp=copy.deepcopy(aqp))) == ""
    other = "object" if split == "image" else "image"
    assert f"split_mode = {other!r}, its command gives {split!r}" in problems(
        lambda c: c.update(aqp={"run": "aqp", "config": dict(aqp["config"], split_mode=other)}))
    assert "epochs = 11" in problems(lambda c: c.update(aqp={"run": "aqp", "config": dict(aqp["config"], epochs=11)}))


@pytest.mark.parametrize("name", SHIPPED)
def test_the_card_leads_with_a_test_set_of_novel_objects(name):
    card = shipped_model(name).card
    test = card["test"]
    assert test["dataset"]["split"] == "novel" and test["dataset"]["folder"] != card["training"]["dataset_folder"]
    entry = next(e for e in card["eval"] if e["run"] == test["run"])
    original = next(r for r in entry["rows"] if r["method"] == "original")
    assert test["o_acc"] == pytest.approx(float(original["o_acc"])) and test["images"] == int(original["images"])
    assert card["training"]["selection"]["label"] in (SELECTION_LABEL, LAST_EPOCH_LABEL)
    readme = shipped_model(name).readme.read_text()
    assert readme == card_markdown(card)           # generated from the card, not edited by hand
    bullets = [line for line in readme.splitlines() if line.startswith("- ")]
    assert bullets[0].startswith(f"- **Test set: {100 * test['o_acc']:.1f} %**")
    assert any(b.startswith("- Selection figure:") for b in bullets[1:])


def test_the_selection_figure_says_whether_it_chose_the_weights():
    assert selection_label("runs/x/train/best.pt") == SELECTION_LABEL
    assert selection_label(Path("runs/x/train/last.pt")) == LAST_EPOCH_LABEL
    assert selection_label("qfaap/shipped/assets/ggcnn/model.pt") == STORED_LABEL
    card = copy.deepcopy(shipped_model("ggcnn").card)
    card["training"]["selection"].update(label=SELECTION_LABEL)
    assert "the figure that picked best.pt" in headline(card)
    card["training"]["selection"].update(label=LAST_EPOCH_LABEL)
    assert "at the final epoch" in headline(card) and "picked best.pt" not in headline(card)
    card["training"]["selection"].update(label=STORED_LABEL, epoch=7)
    assert "images, epoch 7)" in headline(card) and "picked" not in headline(card)
    # a stepped rate is part of how the weights were made
    card["training"]["config"].update(lr=0.001, lr_milestones=[11], lr_gamma=0.1)
    assert "lr 0.001 (x0.1 from epoch 12); " in card_markdown(card)
    card["training"]["config"].update(lr_milestones=[])
    assert "lr 0.001; " in card_markdown(card)


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_model_reproduces_its_check_set_o_acc(name, tmp_path, capsys):
    """Re-render the card's check set and re-score it with the shipped files.

    Tolerance: one image (1 / images). Rendering and inference are deterministic
    on one machine; the image of slack covers another CPU's rounding flipping one
    borderline grasp.
    """
    m = shipped_model(name)
    check = m.card["check"]
    argv = fill_argv(check["argv"], data=str(tmp_path / "data"), checkpoint=str(m.checkpoint), patch=str(m.patch),
                     out=str(tmp_path / "eval"))
    for cmd in argv:
        assert main(cmd) == 0, cmd
    o_acc, images = eval_o_acc(tmp_path / "eval")
    assert images == check["images"]
    assert abs(o_acc - check["o_acc"]) <= 1 / images + 1e-9


@pytest.mark.parametrize("specs, says", [(["cornell-10"], "LABEL=FOLDER"), (["=x"], "LABEL=FOLDER"),
                                         (["a=b=c"], "LABEL=FOLDER"), (["a=x", "a=y"], "given twice")])
def test_a_bad_real_set_spec_is_a_clear_error(specs, says):
    from qfaap.shipped.cards import CardError, parse_real_sets

    with pytest.raises(CardError, match=says):
        parse_real_sets(specs)
    assert parse_real_sets(["cornell-10=../x/cornell-10", "held-out=d"]) == [("cornell-10", Path("../x/cornell-10")),
                                                                           ("held-out", Path("d"))]


def _real_entries(card: dict, label: str) -> list[dict]:
    return sorted((e for e in card.get("real") or [] if e["label"] == label), key=lambda e: e["protocol"])


def test_the_default_card_gives_its_held_out_real_o_acc_under_both_protocols():
    from qfaap.shipped.cards import REAL_PROTOCOLS

    held_out = _real_entries(shipped_model(None).card, "held-out")
    assert [e["protocol"] for e in held_out] == sorted(REAL_PROTOCOLS)
    assert all((e["first"], e["last"], e["images"]) == ("pcd0150", "pcd0199", 50) for e in held_out)


@pytest.mark.slow
def test_the_default_reproduces_its_card_figures_on_cornell_10(real_samples, tmp_path):
    """Re-score the ten real Cornell images of ../shared with the card's commands (slack: one image, as the
    check set's, for another CPU's rounding)."""
    from qfaap.shipped.cards import REAL_PROTOCOLS

    m = shipped_model(None)
    entries = _real_entries(m.card, "cornell-10")
    assert [e["protocol"] for e in entries] == sorted(REAL_PROTOCOLS)
    for e in entries:
        out = tmp_path / e["protocol"]
        (argv,) = fill_argv([e["argv"]], root=str(real_samples / "cornell-10"), checkpoint=str(m.checkpoint),
                            patch=str(m.patch), out=str(out))
        assert main(argv) == 0
        o_acc, images = eval_o_acc(out)
        assert images == e["images"] == 10
        assert abs(o_acc - e["o_acc"]) <= 1 / images + 1e-9
