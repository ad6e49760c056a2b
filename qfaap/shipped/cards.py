"""Model cards: what a shipped model is, the commands that made it, and what those commands measured.

``scripts/ship_model.py`` builds a card (``qfaap/shipped/assets/<name>/card.json``)
from the run folders that the commands of ``scripts/train_<name>.sh`` write:
every figure is read from a run folder (``config.yaml``, ``results.csv``,
``trials.jsonl``, ``metrics.csv``) or from the checkpoint itself, never typed
in, and every run is cited by its folder relative to the script's ``$RUNS``.
:func:`card_mismatches` resolves the embedded commands with the real command
parser (the command line's ``build_parser()``, passed in by the caller, so
that the library never imports its command line) and lists every cited run or field
that they do not produce;
:func:`card_markdown` renders the card as its README.

The card leads with the O-ACC on a test set of novel objects that no step used
for selection; the checkpoint's own held-out O-ACC is kept as the
*selection* figure (the one that picked ``best.pt``, or the final epoch's for
``last.pt``). ``check`` is a small fixed set (the first scenes of the
test set) with its O-ACC and the commands that compute it, so a test can
re-render and re-evaluate it. ``real`` holds the O-ACC on folders of real Cornell
images (``--real LABEL=FOLDER``) under both ``--o-acc-protocol`` values, with the
eval command that gives each figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import math
import re
import shlex
from pathlib import Path
from typing import Any, Iterable, Sequence

from ..config import read_yaml
from ..errors import ConfigError
from ..fileio import read_csv, read_json_object, sha256_file

CARD_FORMAT = "qfaap-model-card"
CARD_VERSION = 2
#: scenes in the check set: few enough for a test to render and score them, the first scenes of the test set
CHECK_SCENES = 8
#: the script variables that name folders; kept symbolic in the card ("$RUNS/eval_square" -> "eval_square")
RUNS_VAR, DATA_VAR = "$RUNS", "$DATA"
SELECTION_LABEL = ("held-out split of the training scenes, the figure that picked best.pt "
                   "(optimistic: chosen as the best of the epochs on these images)")
#: the same figure for a run's final weights, which it did not choose
LAST_EPOCH_LABEL = ("held-out split of the training scenes at the run's final epoch (the weights are last.pt, "
                    "not best.pt: this figure did not choose them)")
#: a checkpoint under another name (a copy, an already shipped model.pt): what is stored, no claim how it was chosen
STORED_LABEL = "held-out split of the training scenes, as stored in the checkpoint"
# the config class each embedded command resolves to (make-dataset has plain flags)
_CONFIGS = {"train-model": ("qfaap.training.config", "TrainConfig"),
            "optimize-aqp": ("qfaap.attack.config", "AQPConfig"),
            "eval": ("qfaap.attack.evaluate", "EvalConfig"),
            "sim-trials": ("qfaap.trials.config", "SimTrialsConfig")}
# fields of a run that its card entry records (and the checker compares with the command)
EVAL_FIELDS = ("mask_shape", "pqgd_iters", "split", "split_mode", "seed", "scale_min", "scale_max", "ring_px")
TRIAL_FIELDS = ("protocol", "methods", "trials", "pqgd_iters", "safety_margin_px", "min_quality", "seed",
                "segmenter")
# training / AQP settings that do not change the weights or the patch
_IGNORED_KEYS = {"out", "root", "checkpoint", "device", "progress", "resume", "threads", "num_workers"}


class CardError(ConfigError):
    """A run folder, card or commands file does not support what the card would claim."""


# --------------------------------------------------------------------------- reading run folders

def _yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise CardError(f"{path} is missing (not a qfaap run folder?)")
    try:
        data = read_yaml(path)   # safe_load, and every way a file can fail is a one-line ConfigError
    except ConfigError as exc:
        raise CardError(str(exc)) from None
    if not data:
        raise CardError(f"{path} is not a YAML mapping")
    return data


def relative_run(folder: Path, runs_root: Path) -> str:
    """``folder`` relative to ``runs_root`` (how the card and the script's ``$RUNS/...`` name it)."""
    try:
        return Path(folder).resolve().relative_to(Path(runs_root).resolve()).as_posix()
    except ValueError:
        raise CardError(f"run folder {folder} is not under the runs root {runs_root}") from None


def dataset_entry(root: Path) -> dict[str, Any]:
    """What a ``make-dataset`` folder holds: its manifest's settings and the number of scenes."""
    from ..sim.dataset import MANIFEST

    root = Path(root)
    if not (root / MANIFEST).is_file():
        raise CardError(f"{root} has no {MANIFEST}: the card cites only datasets that make-dataset rendered")
    spec = _json(root / MANIFEST)
    scenes = len(list(root.glob("**/rgb/*.png"))) if spec.get("kind") == "clutter" else \
        len(list(root.glob("**/pcd*r.png")))
    return {"folder": root.name, "kind": spec.get("kind"), "seed": spec.get("seed"), "size": spec.get("size"),
            "split": spec.get("split"), "hand_prob": spec.get("hand_prob"), "scenes": scenes}


def _json(path: Path) -> dict[str, Any]:
    """A JSON object file of a run or dataset folder; anything else is a :class:`CardError` naming it."""
    return read_json_object(path, CardError, "a file qfaap wrote")


def eval_o_acc(run_dir: Path) -> tuple[float, int]:
    """O-ACC and the number of images of a ``qfaap eval`` run (its ``original`` row)."""
    path = Path(run_dir) / "results.csv"
    rows = read_csv(path)
    first = next((r for r in rows if r.get("method") == "original"), None)
    if first is None:
        raise CardError(f"{path} is missing or has no 'original' row")
    try:
        return float(first["o_acc"]), int(first["images"])
    except (KeyError, TypeError, ValueError):   # a column missing, or not a number
        raise CardError(f"{path}: its 'original' row has no numeric o_acc and images") from None


def eval_entry(run_dir: Path, runs_root: Path) -> dict[str, Any]:
    """A ``qfaap eval`` run: its settings, the test set it scored and every row of its table."""
    run_dir = Path(run_dir)
    cfg = _yaml(run_dir / "config.yaml")
    o_acc, images = eval_o_acc(run_dir)
    rows = [{k: _number(v) for k, v in r.items()} for r in read_csv(run_dir / "results.csv")]
    return {"run": relative_run(run_dir, runs_root), **{k: cfg.get(k) for k in EVAL_FIELDS},
            "dataset": dataset_entry(Path(cfg["root"])), "o_acc": o_acc, "images": images, "rows": rows,
            "checkpoint_sha256": _hash_of(cfg.get("checkpoint"), run_dir),
            "patch_sha256": _hash_of(cfg.get("patch"), run_dir, patch=True)}


def _hash_of(path: str | None, run_dir: Path, patch: bool = False) -> str:
    if patch and path and Path(path).is_dir():
        from ..attack.evaluate import resolve_patch_path

        path = str(resolve_patch_path(path))   # eval read the run folder's best patch
    if not path or not Path(path).is_file():
        raise CardError(f"{run_dir} was made with {path!r}, which is gone: cannot confirm which file it measured")
    return sha256_file(path)


def _number(v: str) -> Any:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return v
    return int(f) if f.is_integer() and "." not in v and "e" not in v.lower() else f


def trials_entry(run_dir: Path, runs_root: Path) -> dict[str, Any]:
    """A ``qfaap sim-trials`` run: its settings and the counts of ``trials.jsonl`` (qfaap.trials.tables)."""
    from ..trials.protocols import make_tasks
    from ..trials.store import TrialStore
    from ..trials.tables import protocol_tables

    run_dir = Path(run_dir)
    cfg = _yaml(run_dir / "config.yaml")
    identity = _json(run_dir / "run.json") if (run_dir / "run.json").is_file() else {}
    if not (run_dir / "trials.jsonl").is_file():
        raise CardError(f"{run_dir} has no trials.jsonl (not a sim-trials run folder?)")
    protocol, methods = cfg["protocol"], list(identity.get("methods") or cfg["methods"])
    units = int(cfg["pairs"] if protocol == "nd-acc" else cfg["scenes"])
    keys = {t.key for t in make_tasks(protocol, units, int(cfg["trials"]), int(cfg["seed"]))}
    records = [r for r in TrialStore(run_dir / "trials.jsonl").records() if r["key"] in keys]
    tables = protocol_tables(protocol, records, methods, units)
    entry = {"run": relative_run(run_dir, runs_root), **{k: cfg.get(k) for k in TRIAL_FIELDS},
             "methods": methods, "units": units,
             "objects_per_scene": cfg.get("objects_per_scene") if protocol == "ch-rate" else None,
             "recorded": len(records), "errors": sum(r.get("status") != "ok" for r in records),
             "overall": {m: _overall(row) for m, row in zip(methods, tables[0].rows)},
             "tables_md": "\n".join(t.markdown() for t in tables),
             "checkpoint_sha256": identity.get("checkpoint_sha256"), "patch_sha256": identity.get("patch_sha256")}
    if len(tables) > 1 and protocol == "ch-rate":
        entry["lift"] = {m: _overall(row) for m, row in zip(methods, tables[1].rows)}
    return entry


def _overall(row: Sequence[str]) -> dict[str, int]:
    """Sum a table row's ``k/n`` cells (one per pair or scene)."""
    cells = [c.split("/") for c in row[1:] if re.fullmatch(r"\d+/\d+", c)]
    return {"hits": sum(int(k) for k, _ in cells), "trials": sum(int(n) for _, n in cells)}


def selection_label(checkpoint: str | Path) -> str:
    """What the held-out figure stored in a train-model checkpoint means, from its file name."""
    name = Path(checkpoint).name
    if name == "last.pt":
        return LAST_EPOCH_LABEL
    return SELECTION_LABEL if name == "best.pt" else STORED_LABEL


def mix_by_folder(mix: Iterable[str]) -> list[str]:
    """``train-model --mix`` specs with each root cut to its folder name, as the card records the main dataset:
    ``cornell:data/sim/real:24`` and a commands file's ``cornell:$DATA/real:24`` both read ``cornell:real:24``."""
    from ..training.config import parse_mix_spec

    return [f"{m.dataset}:{Path(m.root).name}:{m.repeat}" + (f":{m.grid}x{m.grid}" if m.grid > 1 else "")
            for m in map(parse_mix_spec, mix)]


def training_entry(checkpoint: Path, data: dict[str, Any], runs_root: Path | None) -> dict[str, Any]:
    """How the weights were trained: the checkpoint's own config and selection figure, and its run folder."""
    cfg = dict(data.get("train_config") or {})
    metrics = data.get("metrics") or {}
    run = None
    folder = Path(checkpoint).parent
    if runs_root is not None and (folder / "metrics.csv").is_file() and (folder / "config.yaml").is_file():
        run = relative_run(folder, runs_root)
    config = {k: v for k, v in cfg.items() if k not in ("out", "root")}
    if config.get("mix"):
        config["mix"] = mix_by_folder(config["mix"])
    return {"run": run, "dataset_folder": Path(cfg["root"]).name if cfg.get("root") else None, "config": config,
            "selection": {"o_acc": _maybe_float(metrics.get("o_acc")), "images": metrics.get("val_images"),
                          "epoch": metrics.get("epoch"), "epochs": cfg.get("epochs"),
                          "label": selection_label(checkpoint)}}


def aqp_entry(patch: Path, runs_root: Path | None) -> dict[str, Any]:
    """The AQP's optimize-aqp run (settings and its best epoch), if the patch comes from one under ``$RUNS``."""
    folder = Path(patch).parent
    if runs_root is None or not (folder / "metrics.csv").is_file() or not (folder / "config.yaml").is_file():
        return {"run": None}
    cfg = _yaml(folder / "config.yaml")
    rows = read_csv(folder / "metrics.csv")
    best_epoch = int(rows[-1]["best_epoch"]) if rows else None
    best = next(({k: _number(v) for k, v in r.items()} for r in rows if int(r["epoch"]) == best_epoch), None)
    return {"run": relative_run(folder, runs_root),
            "config": {k: v for k, v in cfg.items() if k not in _IGNORED_KEYS and k not in ("dataset",)},
            "best_epoch": best, "epochs_run": len(rows)}


def weights_sha256(state_dict: dict[str, Any]) -> str:
    """Hex SHA-256 of a state dict's names, dtypes, shapes and values (not of the file that holds them)."""
    import hashlib

    h = hashlib.sha256()
    for k in sorted(state_dict):
        t = state_dict[k].detach().cpu().contiguous()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _maybe_float(v: Any) -> float | None:
    return None if v is None else round(float(v), 4)


# --------------------------------------------------------------------------- the check set

def check_argv(size: int, seed: int) -> list[list[str]]:
    """The check set's commands, with ``{data}``, ``{checkpoint}``, ``{patch}`` and ``{out}`` to fill in."""
    return [["make-dataset", "--kind", "clutter", "--n", str(CHECK_SCENES), "--seed", str(seed),
             "--objects", "novel", "--size", str(size), "--workers", "1", "--no-progress", "--out", "{data}"],
            ["eval", "--checkpoint", "{checkpoint}", "--patch", "{patch}", "--dataset", "ocid", "--root", "{data}",
             "--split", "all", "--split-mode", "image", "--pqgd-iters", "0", "--no-noise", "--overlays", "0",
             "--threads", "1", "--no-progress", "--out", "{out}"]]


def fill_argv(argv: Iterable[Sequence[str]], **values: str) -> list[list[str]]:
    """``argv`` with every ``{key}`` replaced by ``values[key]``."""
    return [[tok.format(**values) if "{" in tok else tok for tok in cmd] for cmd in argv]


# --------------------------------------------------------------------------- real images

#: every real-image set of a card is scored under both O-ACC protocols (``qfaap eval --o-acc-protocol``)
REAL_PROTOCOLS = ("exact", "reference")


def real_argv(protocol: str) -> list[str]:
    """The eval command of a real-image figure, with ``{root}``, ``{checkpoint}``, ``{patch}`` and ``{out}``."""
    if protocol not in REAL_PROTOCOLS:
        raise CardError(f"unknown O-ACC protocol {protocol!r} (expected one of {', '.join(REAL_PROTOCOLS)})")
    return ["eval", "--checkpoint", "{checkpoint}", "--patch", "{patch}", "--dataset", "cornell", "--root", "{root}",
            "--split", "all", "--split-mode", "image", "--pqgd-iters", "0", "--no-noise", "--overlays", "0",
            "--o-acc-protocol", protocol, "--threads", "1", "--no-progress", "--out", "{out}"]


def parse_real_sets(specs: Iterable[str]) -> list[tuple[str, Path]]:
    """``--real LABEL=FOLDER`` specs as ``(label, folder)``; a malformed spec or a repeated label is an error."""
    sets: list[tuple[str, Path]] = []
    for spec in specs:
        label, sep, folder = spec.partition("=")
        if not sep or not label or not folder or "=" in folder:
            raise CardError(f"--real {spec!r}: expected LABEL=FOLDER (e.g. cornell-10=../shared/data/real-samples/"
                            "cornell-10)")
        if label in {lab for lab, _ in sets}:
            raise CardError(f"--real: the label {label!r} is given twice")
        sets.append((label, Path(folder)))
    return sets


def real_labels(card: dict[str, Any]) -> list[str]:
    """The real-image sets of a card, in the order they were given."""
    return list(dict.fromkeys(e["label"] for e in card.get("real") or []))


# --------------------------------------------------------------------------- the embedded commands

@dataclasses.dataclass
class ScriptCommand:
    """One command of a commands file, resolved as its CLI would resolve it."""

    tool: str          # a qfaap subcommand, or "ship_model"
    argv: list[str]
    config: Any        # the command's config dataclass (make-dataset, ship_model: the argparse Namespace)

    @property
    def out(self) -> str | None:
        return getattr(self.config, "out", None)


def _defaults(text: str) -> dict[str, str]:
    """``NAME=${NAME:-value}`` lines: the values the script uses when the caller sets nothing."""
    return dict(re.findall(r"^\s*([A-Z_][A-Z0-9_]*)=\$\{\1:-([^}]*)\}\s*$", text, flags=re.M))


def _substitute(token: str, defaults: dict[str, str]) -> str:
    def sub(m: re.Match) -> str:
        name = m.group(1) or m.group(2)
        if f"${name}" in (RUNS_VAR, DATA_VAR):
            return f"${name}"
        return defaults.get(name, "")
    return re.sub(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}|\$([A-Za-z_][A-Za-z0-9_]*)", sub, token)


def script_commands(text: str, repo: Path, parser: argparse.ArgumentParser) -> list[ScriptCommand]:
    """Every ``qfaap ...`` and ``python scripts/ship_model.py ...`` line of a commands file, parsed.

    ``parser`` is the ``qfaap`` command line's (its ``build_parser()``), so
    each command resolves exactly as the CLI resolves it. Folder variables stay
    symbolic (``$RUNS/train``); other variables take their defaults. ``--config``
    files are read relative to ``repo``.
    """
    defaults = _defaults(text)
    lines = re.sub(r"\\\n", " ", text).splitlines()
    commands = []
    for line in lines:
        try:
            tokens = shlex.split(line, comments=True)
        except ValueError:
            continue
        tokens = [t for t in (_substitute(t, defaults) for t in tokens) if t]
        if not tokens:
            continue
        if tokens[0] == "qfaap":
            tool, args = tokens[1], tokens[2:]
            if "--config" in args:
                i = args.index("--config") + 1
                args[i] = str(Path(repo) / args[i])
            try:
                ns = parser.parse_args([tool, *args])
            except SystemExit:
                raise CardError(f"cannot parse the embedded command: {line.strip()}") from None
            config: Any = ns
            if tool in _CONFIGS:
                from ..config import config_from_args

                module, cls = _CONFIGS[tool]
                config = config_from_args(getattr(importlib.import_module(module), cls), ns)
            commands.append(ScriptCommand(tool, tokens, config))
        elif len(tokens) > 1 and tokens[0].startswith("python") and Path(tokens[1]).name == "ship_model.py":
            try:
                ns = ship_parser().parse_args(tokens[2:])
            except SystemExit:
                raise CardError(f"cannot parse the embedded command: {line.strip()}") from None
            commands.append(ScriptCommand("ship_model", tokens, ns))
    return commands


def ship_parser() -> argparse.ArgumentParser:
    """The flags of ``scripts/ship_model.py`` (here, so the card checker parses the same ones)."""
    ap = argparse.ArgumentParser(prog="ship_model.py", description="Ship a model into qfaap/shipped/assets/<name>/ "
                                 "with a card written from the run folders of its commands.")
    ap.add_argument("--name", required=True, help="asset folder name (qfaap/shipped/assets/NAME)")
    ap.add_argument("--update-check", action="store_true",
                    help="only recompute the check-set O-ACC of the shipped NAME (no other flag needed)")
    ap.add_argument("--drop-trials", action="store_true",
                    help="only remove the trial tables of the shipped NAME's card (their logs are not kept) and "
                    "point to docs/results/NAME/; --note replaces the card's note")
    ap.add_argument("--update-real", action="store_true",
                    help="only re-score the shipped NAME on the --real sets (its commands file must pass the same "
                    "--real labels to ship_model.py)")
    ap.add_argument("--real", nargs="*", default=[], metavar="LABEL=FOLDER",
                    help="real Cornell folders scored under both O-ACC protocols for the card, e.g. "
                    "cornell-10=../shared/data/real-samples/cornell-10")
    ap.add_argument("--checkpoint", type=Path, help="the trained model (best.pt of a train-model run)")
    ap.add_argument("--patch", type=Path, help="its AQP (aqp_best.png of an optimize-aqp run)")
    ap.add_argument("--eval", type=Path, nargs="*", default=[],
                    help="qfaap eval run folders (or their results.csv) on the novel-object test set")
    ap.add_argument("--trials", type=Path, nargs="*", default=[], help="qfaap sim-trials run folders")
    ap.add_argument("--commands", type=Path, help="the commands file (scripts/train_NAME.sh) embedded in the card")
    ap.add_argument("--runs", type=Path, help="the script's $RUNS: run folders are cited relative to it "
                    "(default: the common parent of the run folders)")
    ap.add_argument("--note", default="", help="a sentence for the card (what it does not cover, caveats)")
    ap.add_argument("--check-dir", type=Path, help="where the check set is rendered (default: a temporary folder)")
    return ap


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b or a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def _folder_of(value: str | None, var: str) -> str | None:
    """``"$RUNS/eval_square"`` -> ``"eval_square"``; None for a path not under ``var``."""
    if not value or not value.startswith(var + "/"):
        return None
    return value[len(var) + 1:]


@dataclasses.dataclass
class _CardCheck:
    """The card's embedded commands, indexed by the folder each writes, and the problems found so far."""

    commands: list[ScriptCommand]
    by_run: dict[str | None, ScriptCommand]     # "$RUNS/<run>" -> the command that writes it
    by_data: dict[str | None, ScriptCommand]    # "$DATA/<folder>" -> the make-dataset command that writes it
    problems: list[str] = dataclasses.field(default_factory=list)

    @classmethod
    def of(cls, commands: list[ScriptCommand]) -> "_CardCheck":
        """Index ``commands`` by the ``$RUNS`` and ``$DATA`` folders they write."""
        return cls(commands,
                   {_folder_of(c.out, RUNS_VAR): c for c in commands if _folder_of(c.out, RUNS_VAR)},
                   {_folder_of(c.config.out, DATA_VAR): c for c in commands if c.tool == "make-dataset"})


def _command_for(check: _CardCheck, run: str, tool: str, what: str) -> ScriptCommand | None:
    """The ``qfaap tool`` command that writes ``$RUNS/<run>``; None (and a problem) if there is none."""
    cmd = check.by_run.get(run)
    if cmd is None or cmd.tool != tool:
        check.problems.append(f"{what} cites run folder {run!r}, but no `qfaap {tool} ... --out \"$RUNS/{run}\"` "
                              "is in its commands")
        return None
    return cmd


def _compare(check: _CardCheck, what: str, recorded: dict, config: Any, keys: Iterable[str],
             inherited: dict | None = None) -> None:
    """A problem for each of ``keys`` that the card records otherwise than the command's ``config`` gives."""
    for k in keys:
        given = getattr(config, k)
        if k == "precision" and given == "auto":
            continue            # resolved from the hardware on each run; the card records what it became
        if given is None and inherited and k in inherited:
            given = inherited[k]    # left to the checkpoint (optimize-aqp's split settings)
        if k in recorded and not _same(recorded[k], given):
            check.problems.append(f"{what}: the card says {k} = {recorded[k]!r}, its command gives {given!r}")


def _compare_dataset(check: _CardCheck, what: str, ds: dict) -> None:
    """A problem unless a make-dataset command writes the dataset ``ds`` with the settings the card records."""
    cmd = check.by_data.get(ds.get("folder"))
    if cmd is None:
        check.problems.append(f"{what} cites dataset folder {ds.get('folder')!r}, but no `qfaap make-dataset "
                              f"--out \"$DATA/{ds.get('folder')}\"` is in its commands")
        return
    ns = cmd.config
    expect = {"kind": ns.kind, "seed": ns.seed, "size": ns.size, "split": ns.objects, "scenes": ns.n}
    for k, v in expect.items():
        if k in ds and not _same(ds[k], v):
            check.problems.append(f"{what}: the card says dataset {k} = {ds[k]!r}, its make-dataset command "
                                  f"gives {v!r}")


def _check_training(check: _CardCheck, train: dict) -> None:
    """The card's training entry against the one train-model command and the dataset it reads."""
    train_cmds = [c for c in check.commands if c.tool == "train-model"]
    if train.get("run"):
        _command_for(check, train["run"], "train-model", "training")
    if not train.get("config"):
        return
    if len(train_cmds) != 1:
        check.problems.append(f"training: the commands hold {len(train_cmds)} train-model commands, expected one")
        return
    cfg = train_cmds[0].config
    keys = [k for k in train["config"] if k not in _IGNORED_KEYS and k != "mix" and hasattr(cfg, k)]
    _compare(check, "training", train["config"], cfg, keys)
    if mix_by_folder(train["config"].get("mix") or []) != mix_by_folder(cfg.mix):
        check.problems.append(f"training: the card says mix = {train['config'].get('mix')!r}, its command gives "
                              f"{list(cfg.mix)!r}")
    root_folder = _folder_of(cfg.root, DATA_VAR)
    if train.get("dataset_folder") != root_folder:
        check.problems.append(f"training: the card says dataset folder {train.get('dataset_folder')!r}, "
                              f"its train-model command reads {cfg.root!r}")
    elif root_folder not in check.by_data:
        check.problems.append(f"training: no make-dataset command writes {cfg.root!r}")


def _check_aqp(check: _CardCheck, aqp: dict, train: dict) -> None:
    """The card's AQP entry against its optimize-aqp command (unset split settings come from the training)."""
    if not aqp.get("run"):
        return
    cmd = _command_for(check, aqp["run"], "optimize-aqp", "aqp")
    if cmd is not None:
        _compare(check, "aqp", aqp.get("config") or {}, cmd.config,
                 [k for k in (aqp.get("config") or {}) if hasattr(cmd.config, k)], train.get("config"))


def _check_evals(check: _CardCheck, card: dict[str, Any]) -> None:
    """Each eval entry against its eval command and dataset; the test run must be one of them."""
    for entry in card.get("eval", []):
        what = f"eval {entry['run']}"
        cmd = _command_for(check, entry["run"], "eval", what)
        if cmd is not None:
            _compare(check, what, entry, cmd.config, EVAL_FIELDS)
            if _folder_of(cmd.config.root, DATA_VAR) != entry["dataset"]["folder"]:
                check.problems.append(f"{what}: the card says it scored {entry['dataset']['folder']!r}, "
                                      f"its command reads {cmd.config.root!r}")
        _compare_dataset(check, what, entry["dataset"])
    test = card.get("test") or {}
    if test and test.get("run") not in {e["run"] for e in card.get("eval", [])}:
        check.problems.append(f"test: its run {test.get('run')!r} is not one of the card's eval runs")


def _check_trials(check: _CardCheck, trials: list[dict]) -> None:
    """Each trials entry against its sim-trials command: settings, units, and no more trials than it runs."""
    for entry in trials:
        what = f"trials {entry['run']}"
        cmd = _command_for(check, entry["run"], "sim-trials", what)
        if cmd is None:
            continue
        _compare(check, what, entry, cmd.config, TRIAL_FIELDS)
        units = cmd.config.pairs if entry["protocol"] == "nd-acc" else cmd.config.scenes
        if entry["units"] != units:
            check.problems.append(f"{what}: the card says {entry['units']} units, its command {units}")
        if entry["recorded"] > entry["units"] * entry["trials"]:
            check.problems.append(f"{what}: {entry['recorded']} trials recorded, more than the "
                                  f"{entry['units']} x {entry['trials']} its command runs")


def _check_ship(check: _CardCheck, card: dict[str, Any]) -> None:
    """The commands ship this card's name, passing ship_model.py every eval and trials run the card cites."""
    ships = [c for c in check.commands if c.tool == "ship_model" and c.config.name == card.get("name")]
    if not ships:
        check.problems.append(f"the commands never run `scripts/ship_model.py --name {card.get('name')}`")
        return
    given = [label for label, _ in parse_real_sets(ships[0].config.real)]
    if given != real_labels(card):
        check.problems.append(f"the card's real-image sets are {real_labels(card)}, its ship_model.py command's "
                              f"--real gives {given}")
    cited_by_ship = {_folder_of(str(p), RUNS_VAR) for p in [*ships[0].config.eval, *ships[0].config.trials]}
    for entry in [*card.get("eval", []), *card.get("trials", [])]:
        if entry["run"] not in cited_by_ship:
            check.problems.append(f"run {entry['run']!r} is in the card but not passed to ship_model.py by its "
                                  "commands")


def card_mismatches(card: dict[str, Any], repo: Path, parser: argparse.ArgumentParser) -> list[str]:
    """Everything the card cites that its embedded commands do not produce (empty: the card matches).

    ``parser``: the ``qfaap`` command line's (its ``build_parser()``), as :func:`script_commands`.
    """
    try:
        commands = script_commands(card.get("commands", ""), repo, parser)
    except ConfigError as exc:
        return [str(exc)]
    check = _CardCheck.of(commands)
    train = card.get("training") or {}
    _check_training(check, train)
    _check_aqp(check, card.get("aqp") or {}, train)
    _check_evals(check, card)
    _check_trials(check, card.get("trials", []))
    _check_ship(check, card)
    return check.problems


# --------------------------------------------------------------------------- rendering

def _pct(v: Any) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * float(v):.1f}"


def headline(card: dict[str, Any]) -> str:
    """One line: the test-set O-ACC first, then the check and selection figures."""
    parts = []
    test = card.get("test")
    if test:
        parts.append(f"O-ACC {_pct(test['o_acc'])} % on its novel-object test set ({test['images']} images, "
                     "not used for selection)")
    check = card.get("check")
    if check and check.get("o_acc") is not None:
        parts.append(f"{_pct(check['o_acc'])} % on the {check['images']}-image check set")
    sel = (card.get("training") or {}).get("selection") or {}
    if sel.get("o_acc") is not None:
        what = {SELECTION_LABEL: "the figure that picked best.pt",
                LAST_EPOCH_LABEL: "at the final epoch"}.get(sel.get("label"), f"epoch {sel.get('epoch')}")
        parts.append(f"selection O-ACC {_pct(sel['o_acc'])} % ({sel.get('images')} held-out training-scene images, "
                     f"{what})")
    return "; ".join(parts)


def _cmd_line(argv: Sequence[str]) -> str:
    return "qfaap " + " ".join(shlex.quote(t) for t in argv)


def _trials_markdown(card: dict[str, Any]) -> list[str]:
    """The card's "Simulated trials" section: its tables, or where the tables of these files are."""
    lines = ["## Simulated trials", ""]
    if card.get("trials"):
        for t in card["trials"]:
            unit = "pairs" if t["protocol"] == "nd-acc" else "scenes"
            lines += [f"### {t['protocol']}, {t['units']} {unit} x {t['trials']} trials, safety margin "
                      f"{t['safety_margin_px']} px, PQGD N = {t['pqgd_iters']}, seed {t['seed']} (run `{t['run']}`)", "",
                      f"{t['recorded']} trials recorded, {t['errors']} errors.", "", t["tables_md"], ""]
    elif card.get("trials_elsewhere"):
        lines += [f"Not in this card: the ND-ACC and CH-Rate tables of these files are in "
                  f"`{card['trials_elsewhere']}`, made by `MODEL={card.get('name')} bash scripts/results/nd_acc.sh` "
                  "(and `ch_rate.sh`) and rebuilt from their committed trial logs by "
                  "`bash scripts/results/regenerate.sh`.", ""]
    else:
        lines += ["None in this card.", ""]
    return lines


def _real_markdown(card: dict[str, Any]) -> list[str]:
    """The card's "Real images" section: O-ACC of each real set under both protocols, and the command."""
    entries = card.get("real") or []
    if not entries:
        return []
    lines = ["## O-ACC on real Cornell images", "",
             "Top-1 grasp, `qfaap eval --o-acc-protocol exact` (qfaap's decoding and metric) and `reference` (the "
             "GR-ConvNet / QFAAP authors' evaluation; docs/published-weights.md lists the differences).", "",
             # quotable blocks (scripts/results/quote.py): the table, then the command
             "<!-- table: real -->",
             "| set | images | O-ACC exact (%) | O-ACC reference (%) |", "|---|---|---|---|"]
    for label in real_labels(card):
        by = {e["protocol"]: e for e in entries if e["label"] == label}
        first = next(iter(by.values()))
        lines.append(f"| {label} (`{first['folder']}`, {first['first']}-{first['last']}) | {first['images']} | "
                     + " | ".join(_pct(by[p]["o_acc"]) if p in by else "—" for p in REAL_PROTOCOLS) + " |")
    lines += ["", "<!-- table: real-command -->", "Each figure is this command (`{root}`: the set's folder; `{checkpoint}`, `{patch}`: the shipped "
              "files; `{out}`: a fresh folder) with its protocol; `tests/test_shipped.py` re-scores cornell-10:", "",
              "```bash", _cmd_line(real_argv("exact")), "```", ""]
    return lines


def card_markdown(card: dict[str, Any]) -> str:
    """The card's README.md: generated, so it says nothing the card does not hold."""
    m = card["model"]
    name = card["name"]
    # cards written before depth kinds existed hold rgb models or the stored depth ("distance")
    depth = f", {m.get('depth_kind', 'distance')} depth" if m["modality"] != "rgb" else ""
    lines = [f"# Shipped model `{name}`: {m['model_name']} ({m['modality']}{depth}, {m['input_size']} px) and its AQP",
             "",
             "Generated by `scripts/ship_model.py` from the run folders of "
             f"`{card.get('commands_file')}` (embedded in `card.json`); do not edit by hand.", "",
             "| file | what |", "|---|---|",
             f"| `model.pt` | {m['model_name']}, {m['modality']} input{depth}, {m['input_size']} px, "
             f"{m['parameters']:,} parameters; a weights-only qfaap checkpoint (`torch.load(..., weights_only=True)`) |",
             f"| `aqp.png` | its Adversarial Quality Patch, 3×{m['input_size']}×{m['input_size']}, lossless 8-bit RGB |",
             "| `card.json` | the commands, the run folders they wrote and every figure below, machine-readable |",
             "", "## O-ACC", ""]
    test = card.get("test")
    if test:
        ds = test["dataset"]
        lines.append(f"- **Test set: {_pct(test['o_acc'])} %** on {test['images']} images of {ds['scenes']} "
                     f"{ds['kind']} scenes of **{ds['split']}** objects (make-dataset seed {ds['seed']}, {ds['size']} px; "
                     f"run `{test['run']}`). No step of the training or the AQP saw these objects or chose by them.")
    else:
        lines.append("- Test set: not in this card (no eval run on a novel-object test set was passed).")
    check = card.get("check")
    if check and check.get("o_acc") is not None:
        lines.append(f"- Check set: {_pct(check['o_acc'])} % on {check['images']} images, the first {CHECK_SCENES} "
                     "scenes of the test set; `tests/test_shipped.py` re-renders and re-scores them with these "
                     "commands (`{data}`, `{out}`: fresh folders; `{checkpoint}`, `{patch}`: the shipped files):")
        lines += ["", "  ```bash", *(f"  {_cmd_line(a)}" for a in check["argv"]), "  ```"]
    sel = (card.get("training") or {}).get("selection") or {}
    if sel.get("o_acc") is not None:
        lines.append(f"- Selection figure: {_pct(sel['o_acc'])} % on {sel.get('images')} images of the "
                     f"{sel['label']}; epoch {sel.get('epoch')} of {sel.get('epochs')}.")
    lines.append("")
    lines += _real_markdown(card)
    for entry in card.get("eval", []):
        lines += [f"## Dataset evaluation, patch in {entry['mask_shape']} masks (run `{entry['run']}`)", "",
                  f"{entry['images']} images of `{entry['dataset']['folder']}`, split {entry['split']}, placement seed "
                  f"{entry['seed']}, PQGD N = {', '.join(map(str, entry['pqgd_iters']))}.", "",
                  "| Method | O-ACC (%) | Q-ACC (%) | Q-ACC-raw (%) | Ring max Q |", "|---|---|---|---|---|"]
        for r in entry["rows"]:
            ring = r.get("ring_max_q")
            lines.append(f"| {r['method']} | {_pct(r['o_acc'])} | {_pct(r['q_acc'])} | {_pct(r['q_acc_raw'])} | "
                         f"{'—' if ring in (None, '') else f'{float(ring):.3f}'} |")
        lines.append("")
    lines += _trials_markdown(card)
    train = card.get("training") or {}
    cfg = train.get("config") or {}
    lines += ["## How it was made", "",
              f"`bash {card.get('commands_file')}` runs every step; the card cites its run folders relative to "
              "the script's `$RUNS`.", "",
              f"- training: {cfg.get('model')} on `{train.get('dataset_folder')}` ({cfg.get('dataset')} layout), "
              f"{cfg.get('epochs')} epochs x {cfg.get('batches_per_epoch') or 'all'} batches of {cfg.get('batch_size')}, "
              f"lr {cfg.get('lr')}"
              + (f" (x{cfg.get('lr_gamma', 0.1)} from epoch {', '.join(str(m + 1) for m in cfg['lr_milestones'])})"
                 if cfg.get("lr_milestones") else "") + "; "
              + (f"run `{train['run']}`" if train.get("run") else "its run folder is not kept (the config and the "
                 "selection figure are read from the checkpoint)"),
              ]
    aqp = card.get("aqp") or {}
    if aqp.get("run"):
        a, best = aqp.get("config") or {}, aqp.get("best_epoch") or {}
        lines.append(f"- AQP: {a.get('variant')} loss, {a.get('placement')} placement, {aqp.get('epochs_run')} epochs "
                     f"x {a.get('batches_per_epoch') or 'all'} batches; best by {a.get('best_metric')} at epoch "
                     f"{best.get('epoch')} (validation Q-ACC {_pct(best.get('q_acc'))} %); run `{aqp['run']}`")
    else:
        lines.append("- AQP: its run folder is not kept")
    if card.get("note"):
        lines += ["", card["note"]]
    return "\n".join(lines) + "\n"
