"""Ship a trained model and its AQP into qfaap/shipped/assets/<name>/ with a card written from its run folders.

    python scripts/ship_model.py --name grconvnet --commands scripts/train_grconvnet.sh --runs runs/grconvnet \
        --checkpoint runs/grconvnet/train/best.pt --patch runs/grconvnet/aqp/aqp_best.png \
        --eval runs/grconvnet/eval_square runs/grconvnet/eval_hand \
        --trials runs/grconvnet/nd_acc/margin0 runs/grconvnet/nd_acc/margin8 runs/grconvnet/ch_rate/margin0 runs/grconvnet/ch_rate/margin8
    python scripts/ship_model.py --name ggcnn --update-check     # only recompute the check-set O-ACC
    python scripts/ship_model.py --name ggcnn --drop-trials --note "..."   # trial tables live in docs/results/
    python scripts/ship_model.py --name grconvnet --update-real --real cornell-10=../shared/data/real-samples/cornell-10

Every figure of the card is read from the run folders (and the checkpoint's own
training record); a run made with other weights or another patch, an eval that
did not score novel objects, or a card that its commands file does not produce
(qfaap.shipped.cards.card_mismatches) is refused before anything is written. The
check set (the first scenes of the test set) is rendered and scored with the
commands the card records. Optimiser and RNG state are dropped from the
shipped checkpoint; absolute paths in its config become folder names.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a file from any folder: the checkout's qfaap
    sys.path.insert(0, str(REPO))

from qfaap.errors import QfaapError
from qfaap.fileio import atomic_torch_save, atomic_write_bytes, atomic_write_text, sha256_file
from qfaap.shipped.cards import (CARD_FORMAT, CARD_VERSION, REAL_PROTOCOLS, CardError, aqp_entry, card_markdown,
                                 card_mismatches, check_argv, eval_entry, eval_o_acc, fill_argv, parse_real_sets,
                                 real_argv, ship_parser, training_entry, trials_entry, weights_sha256)
from qfaap.shipped.registry import (ASSETS, CARD_FILE, CHECKPOINT_FILE, PATCH_FILE, README_FILE, ShippedModel,
                                    shipped_model)

KEEP = ("format", "format_version", "model_name", "model_kwargs", "modality", "in_channels", "input_size",
        "depth_kind", "train_config", "metrics", "state_dict")
#: the test set's make-dataset seed when a card has none (scene i of a seed is the same at any --n)
DEFAULT_TEST_SEED = 1000


def compute_check(checkpoint: Path, patch: Path, size: int, seed: int, work: Path | None) -> dict:
    """Render the check set and score it with the card's commands: ``{"argv", "o_acc", "images"}``."""
    from qfaap.cli import main as qfaap_main

    argv = check_argv(size, seed)
    with tempfile.TemporaryDirectory(prefix="qfaap-check-") as tmp:
        base = Path(work) if work else Path(tmp)
        filled = fill_argv(argv, data=str(base / "data"), checkpoint=str(checkpoint), patch=str(patch),
                           out=str(base / "eval"))
        for cmd in filled:
            if qfaap_main(cmd) != 0:
                raise CardError(f"the check-set command failed: qfaap {' '.join(cmd)}")
        o_acc, images = eval_o_acc(base / "eval")
    return {"argv": argv, "o_acc": o_acc, "images": images}


def compute_real(checkpoint: Path, patch: Path, specs: list[str], work: Path | None) -> list[dict]:
    """Score each ``LABEL=FOLDER`` of real Cornell images under both O-ACC protocols with the card's command."""
    from qfaap.cli import main as qfaap_main

    entries = []
    for label, root in parse_real_sets(specs):
        ids = sorted(p.name[:-len("r.png")] for p in root.rglob("pcd*r.png"))
        if not ids:
            raise CardError(f"--real {label}={root}: no Cornell images (pcdNNNNr.png) in that folder")
        for protocol in REAL_PROTOCOLS:
            argv = real_argv(protocol)
            with tempfile.TemporaryDirectory(prefix="qfaap-real-") as tmp:
                out = (Path(work) if work else Path(tmp)) / f"real_{label}_{protocol}"
                cmd = fill_argv([argv], root=str(root), checkpoint=str(checkpoint), patch=str(patch), out=str(out))[0]
                if qfaap_main(cmd) != 0:
                    raise CardError(f"the real-image command failed: qfaap {' '.join(cmd)}")
                o_acc, images = eval_o_acc(out)
            entries.append({"label": label, "folder": root.name, "first": ids[0], "last": ids[-1], "images": images,
                            "protocol": protocol, "o_acc": o_acc, "argv": argv})
    return entries


def _write_card(folder: Path, card: dict) -> None:
    atomic_write_text(folder / CARD_FILE, json.dumps(card, indent=1) + "\n")
    atomic_write_text(folder / README_FILE, card_markdown(card))


def _run_folder(path: Path) -> Path:
    return path.parent if path.is_file() else path


def _repo_relative(path: Path) -> str:
    try:
        return path.resolve().relative_to(REPO).as_posix()
    except ValueError:
        return path.as_posix()


def update_check(name: str, work: Path | None) -> dict:
    """Recompute only the check-set figure of the shipped ``name`` and rewrite its card and README."""
    model, card = _shipped_card(name)
    seed = (card.get("test") or {}).get("dataset", {}).get("seed", DEFAULT_TEST_SEED)
    card["check"] = compute_check(model.checkpoint, model.patch, int(card["model"]["input_size"]), int(seed), work)
    _write_card(model.folder, card)
    return card


def _reembedded(card: dict) -> dict:
    """``card`` with its commands file embedded again as it is now; refused if the commands no longer make it."""
    from qfaap.cli import build_parser

    commands_file = REPO / card["commands_file"]
    if not commands_file.is_file():
        raise CardError(f"the card's commands file is gone: {commands_file}")
    card = dict(card, commands=commands_file.read_text())
    problems = card_mismatches(card, REPO, build_parser())
    if problems:
        raise CardError(f"the card would not match {card['commands_file']}: " + "; ".join(problems))
    return card


def _shipped_card(name: str) -> tuple[ShippedModel, dict]:
    """The shipped ``name`` and a copy of its card; refused for a card older than ship_model.py's format."""
    model = shipped_model(name)
    card = dict(model.card)
    if card.get("format") != CARD_FORMAT:
        raise CardError(f"{model.folder / CARD_FILE} predates ship_model.py's cards; ship {name} again first")
    return model, card


def _ship_note(card: dict, name: str) -> str | None:
    """The --note that the card's commands file passes to ship_model.py for ``name`` (None: no such command)."""
    from qfaap.cli import build_parser
    from qfaap.shipped.cards import script_commands

    commands_file = REPO / card["commands_file"]
    if not commands_file.is_file():
        return None
    ships = [c for c in script_commands(commands_file.read_text(), REPO, build_parser())
             if c.tool == "ship_model" and c.config.name == name]
    return ships[0].config.note if ships else None


def update_real(name: str, specs: list[str], work: Path | None) -> dict:
    """Re-score the shipped ``name`` on the real-image sets ``specs`` and rewrite its card (commands re-embedded,
    the note as its ship_model.py command now gives it)."""
    if not specs:
        raise CardError("--update-real needs --real LABEL=FOLDER ...")
    model, card = _shipped_card(name)
    card["real"] = compute_real(model.checkpoint, model.patch, specs, work)
    card["note"] = _ship_note(card, name) or card.get("note", "")
    card = _reembedded(card)
    _write_card(model.folder, card)
    return card


def drop_trials(name: str, note: str) -> dict:
    """Remove the trial tables of the shipped ``name``'s card, which then points to ``docs/results/<name>/``
    (tables regenerated from committed logs) where that folder exists. The card embeds its commands file again as it is now, and takes
    ``note`` (default: the note its ship_model.py command passes); refused if those commands no longer produce
    the rest of the card. The weights, the patch and every other figure stay."""
    model, card = _shipped_card(name)
    note = note or _ship_note(card, name) or ""
    published = REPO / "docs" / "results" / name
    card.update(trials=[], note=note, trials_elsewhere=f"docs/results/{name}/" if published.is_dir() else None)
    card = _reembedded(card)
    _write_card(model.folder, card)
    return card


def ship(args) -> dict:
    from qfaap.models.checkpoint import load_checkpoint, read_checkpoint

    for flag in ("checkpoint", "patch", "commands"):
        if getattr(args, flag) is None:
            raise CardError(f"--{flag} is required (or --update-check)")
    if not args.patch.is_file():
        raise CardError(f"patch not found: {args.patch}")
    if not args.commands.is_file():
        raise CardError(f"commands file not found: {args.commands}")
    data = read_checkpoint(args.checkpoint)            # weights_only=True
    model, _ = load_checkpoint(args.checkpoint)        # the weights fit the architecture it names
    evals, trials = [_run_folder(p) for p in args.eval], [_run_folder(p) for p in args.trials]
    folders = evals + trials
    runs_root = args.runs or (Path(os.path.commonpath([str(p.resolve().parent) for p in folders])) if folders else None)
    ckpt_sha, patch_sha = sha256_file(args.checkpoint), sha256_file(args.patch)

    eval_entries = [eval_entry(p, runs_root) for p in evals]
    trial_entries = [trials_entry(p, runs_root) for p in trials]
    for e in [*eval_entries, *trial_entries]:
        if e["checkpoint_sha256"] != ckpt_sha:
            raise CardError(f"run {e['run']} measured another checkpoint than {args.checkpoint}")
        if e["patch_sha256"] not in (None, patch_sha):
            raise CardError(f"run {e['run']} used another patch than {args.patch}")
    for e in eval_entries:
        if e["dataset"]["split"] != "novel":
            raise CardError(f"eval run {e['run']} scored {e['dataset']['folder']} ({e['dataset']['split']} objects); "
                            "the card's tables are on a test set of novel objects (make-dataset --objects novel)")
        if e["split"] != "all":
            raise CardError(f"eval run {e['run']} scored the {e['split']} split of its test set; use --split all")
    if len({(e["dataset"]["folder"], e["images"]) for e in eval_entries}) > 1:
        raise CardError("the eval runs scored different test sets; pass the runs of one test set")

    card = {
        "format": CARD_FORMAT, "version": CARD_VERSION, "name": args.name,
        "model": {k: data[k] for k in ("model_name", "modality", "input_size", "model_kwargs")}
                 | {"depth_kind": model.depth_kind, "parameters": sum(p.numel() for p in model.parameters())},
        # what the runs measured (a training checkpoint), and how to tell the shipped files hold the same
        "files": {"measured_checkpoint_sha256": ckpt_sha, "weights_sha256": weights_sha256(data["state_dict"]),
                  "patch_sha256": patch_sha},
        "commands_file": _repo_relative(args.commands), "commands": args.commands.read_text(),
        "training": training_entry(args.checkpoint, data, runs_root),
        "aqp": aqp_entry(args.patch, runs_root),
        "test": ({k: eval_entries[0][k] for k in ("run", "o_acc", "images", "dataset")} if eval_entries else None),
        "eval": eval_entries, "trials": trial_entries, "note": args.note,
        "real": [{"label": label} for label, _ in parse_real_sets(args.real)],   # scored below, once the card matches
    }
    from qfaap.cli import build_parser

    problems = card_mismatches(card, REPO, build_parser())
    if problems:
        raise CardError(f"the card would not match {args.commands}: " + "; ".join(problems))
    seed = card["test"]["dataset"]["seed"] if card["test"] else DEFAULT_TEST_SEED
    card["check"] = compute_check(args.checkpoint, args.patch, int(data["input_size"]), int(seed), args.check_dir)
    card["real"] = compute_real(args.checkpoint, args.patch, args.real, args.check_dir)

    dest = ASSETS / args.name
    dest.mkdir(parents=True, exist_ok=True)
    if args.checkpoint.resolve() != (dest / CHECKPOINT_FILE).resolve():
        shipped = {k: data[k] for k in KEEP if k in data}
        cfg = dict(shipped.get("train_config") or {})
        for key in ("root", "out"):
            if cfg.get(key):
                cfg[key] = Path(cfg[key]).name
        shipped["train_config"] = cfg
        atomic_torch_save(shipped, dest / CHECKPOINT_FILE)
    if args.patch.resolve() != (dest / PATCH_FILE).resolve():
        atomic_write_bytes(dest / PATCH_FILE, args.patch.read_bytes())
    _write_card(dest, card)
    return card


def main(argv: list[str] | None = None) -> int:
    args = ship_parser().parse_args(argv)
    try:
        if args.drop_trials:
            card = drop_trials(args.name, args.note)
        elif args.update_check:
            card = update_check(args.name, args.check_dir)
        elif args.update_real:
            card = update_real(args.name, args.real, args.check_dir)
        else:
            card = ship(args)
    except QfaapError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    folder = ASSETS / args.name
    size = sum(p.stat().st_size for p in folder.iterdir() if p.is_file())
    done = "updated the card of" if args.drop_trials or args.update_check or args.update_real else "shipped"
    print(f"{done} {args.name} in {folder} ({size / 1024:.0f} KiB): check set O-ACC "
          f"{100 * card['check']['o_acc']:.1f} % on {card['check']['images']} images")
    for e in card.get("real") or []:
        print(f"real {e['label']} ({e['images']} images, {e['protocol']}): O-ACC {100 * e['o_acc']:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
