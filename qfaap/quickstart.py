"""The main job in one call: shipped (or freshly trained) model + AQP -> evaluation -> simulated trials.

``run_quickstart(cfg)`` renders a fresh synthetic test set of *novel*
objects, prints the AQP / AQP&PQGD table (with the noise control), runs a short
ND-ACC and CH-Rate trial set, and writes everything into one folder with a
``report.md``. With ``from_scratch`` it first renders a training set, trains a
model and optimises its AQP with small budgets. Every stage reuses the
library functions behind the commands (make-dataset, train-model, optimize-aqp, eval,
sim-trials), so the quickstart shows exactly what a user would run by hand.
Re-running with the same ``out`` resumes: finished stages are skipped.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

from .config import device_field, precision_field
from .errors import ConfigError
from .policy.methods import method_description
from .runtime.precision import check_precision
from .shipped.cards import headline
from .shipped.registry import ASSETS, DEFAULT_MODEL, resolve_model_files, shipped_model, shipped_names

Log = Callable[[str], None]


@dataclass
class QuickstartConfig:
    out: str | None = field(default=None, metadata={"help": "report folder (default runs/quickstart/<time>)"})
    from_scratch: bool = field(default=False, metadata={
        "help": "render a training set, train a model and optimise its AQP first (small budgets)"})
    model: str | None = field(default=None, metadata={
        "help": f"shipped model to use: {', '.join(shipped_names()) or 'none shipped'} (default {DEFAULT_MODEL})"})
    checkpoint: str | None = field(default=None, metadata={
        "help": "model to use (default: the shipped one); a model of your own needs its --patch"})
    patch: str | None = field(default=None, metadata={"help": "AQP to use (default: the shipped one)"})
    test_scenes: int = field(default=16, metadata={"help": "clutter scenes of novel objects in the test set"})
    pairs: int = field(default=5, metadata={"help": "ND-ACC object pairs"})
    scenes: int = field(default=5, metadata={"help": "CH-Rate clutter scenes"})
    trials: int = field(default=3, metadata={"help": "trials per pair / scene"})
    methods: list[str] = field(default_factory=lambda: ["original", "original-sz", "qfaap", "noise-sz"],
                               metadata={"help": "policy methods in the trials"})
    pqgd_iters: int = field(default=5, metadata={"help": "PQGD iterations in the trials (the eval adds N=1)"})
    # Zeroing the mask alone leaves the smoothed quality that spills past the hand's edge, and the
    # zeroing methods then grasp within a few px of the hand (docs/sim-trials.md, "Results"); 8 px
    # (about 8 mm at the observation height) removes that rim. sim-trials keeps the paper's 0.
    safety_margin_px: int = field(default=8, metadata={
        "help": "zero the quality this many px around the hand too (0: the mask only, as the paper)"})
    recommended: bool = field(default=True, metadata={
        "help": "add the recommended policy (the method recommended: free objects only, 3D gripper check) as one "
                "more row of the trial tables (docs/sim-trials.md, 'The methods')"})
    save_frames: int = field(default=2, metadata={"help": "trial pictures per protocol"})
    seed: int = field(default=1000, metadata={"help": "seed of the fresh test set and trials"})
    # trial workers run one torch thread each, so one worker would leave a core of a 2-core machine idle
    workers: int = field(default_factory=lambda: min(2, os.cpu_count() or 1), metadata={
        "help": "worker processes for rendering and trials (default: 2, or 1 on a 1-core machine)"})
    device: str = device_field()
    precision: str = precision_field()
    # --from-scratch budgets (CPU minutes, not the paper's settings)
    train_scenes: int = field(default=120, metadata={"help": "--from-scratch: clutter scenes to train on"})
    train_epochs: int = field(default=6, metadata={"help": "--from-scratch: training epochs"})
    train_batches: int = field(default=30, metadata={"help": "--from-scratch: batches per training epoch"})
    aqp_epochs: int = field(default=4, metadata={"help": "--from-scratch: AQP epochs"})
    aqp_batches: int = field(default=15, metadata={"help": "--from-scratch: batches per AQP epoch"})
    progress: bool = field(default=True, metadata={"help": "progress bars"})


def _require_files(checkpoint: str | Path, patch: str | Path | None = None) -> None:
    """A one-line ConfigError naming the first of the model files (``patch``: if given) that is not there."""
    for path, what in ((checkpoint, "checkpoint"), (patch, "patch")):
        if path is not None and not Path(path).is_file():
            raise ConfigError(f"{what} not found: {path}")


def resolve_assets(cfg: QuickstartConfig) -> tuple[Path, Path, dict]:
    """``(checkpoint, patch, card)`` the quickstart uses without ``--from-scratch``.

    ``--model`` (default: the shipped default) picks a shipped model; ``--checkpoint``
    and ``--patch`` replace its files one by one, and the report then calls the assets user-supplied.
    A ``--checkpoint`` without ``--patch`` gets a shipped AQP only when it is a shipped model's file
    (:func:`qfaap.shipped.registry.resolve_model_files`, the rule of every command): an AQP is
    optimised against one network, so any other checkpoint is a one-line ConfigError asking for its ``--patch``.
    """
    if cfg.checkpoint:
        checkpoint, patch = resolve_model_files(cfg.checkpoint, cfg.patch, needs_patch=True)
        if not patch:
            _require_files(checkpoint)     # one that is not there is "not found", not "not shipped"
            raise ConfigError(f"--checkpoint {cfg.checkpoint} is not a shipped model: name its AQP with --patch "
                              "(an AQP is optimised against one network), or use --from-scratch")
        return Path(checkpoint), Path(patch), {"source": "user-supplied"}
    shipped = shipped_model(cfg.model)
    if cfg.patch:
        return shipped.checkpoint, Path(cfg.patch), {"source": "user-supplied"}
    readme = shipped.readme.relative_to(ASSETS.parents[2])     # qfaap/shipped/assets/<name>/README.md, installed or not
    return shipped.checkpoint, shipped.patch, {"source": f"shipped model `{shipped.name}` ({readme})",
                                               "summary": headline(shipped.card)}


def _validate(cfg: QuickstartConfig) -> None:
    for name in ("test_scenes", "pairs", "scenes", "trials", "pqgd_iters", "train_scenes", "train_epochs",
                 "train_batches", "aqp_epochs", "aqp_batches"):
        if getattr(cfg, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(cfg, name)}")
    if cfg.workers < 0:
        raise ConfigError(f"--workers must not be negative, got {cfg.workers}")
    check_precision(cfg.precision)
    if cfg.model is not None:
        if cfg.from_scratch:
            raise ConfigError("--model picks a shipped model; --from-scratch trains its own: use one of them")
        shipped_model(cfg.model)   # a bad name is an error listing the shipped ones, before any work


def _train_from_scratch(cfg: QuickstartConfig, out: Path, log: Log) -> tuple[Path, Path]:
    from .attack.config import AQPConfig
    from .attack.optimize import optimize_aqp
    from .sim.dataset import DatasetSpec, make_dataset
    from .training.config import TrainConfig
    from .training.loop import train

    model_name, size = "ggcnn", 216
    data = out / "train-data"
    log(f"[1/3] rendering {cfg.train_scenes} training clutter scenes -> {data}")
    make_dataset(DatasetSpec(kind="clutter", n=cfg.train_scenes, seed=cfg.seed + 1, size=size, split="train"),
                 data, workers=cfg.workers, progress=cfg.progress)
    train_dir = out / "train"
    checkpoint = train_dir / "best.pt"
    if not checkpoint.is_file() or not (train_dir / "done").is_file():
        log(f"[2/3] training {model_name} for {cfg.train_epochs} x {cfg.train_batches} batches -> {train_dir}")
        tcfg = TrainConfig(dataset="ocid", root=str(data), model=model_name, modality="rgb", input_size=size,
                           epochs=cfg.train_epochs, batches_per_epoch=cfg.train_batches, num_workers=0,
                           device=cfg.device, precision=cfg.precision, checkpoint_every=10, max_eval_samples=24,
                           progress=cfg.progress, out=str(train_dir))
        train(tcfg, resume=(train_dir / "last.pt").is_file(), log=log)
        (train_dir / "done").write_text("")
    aqp_dir = out / "aqp"
    patch = aqp_dir / "aqp_best.png"
    if not patch.is_file() or not (aqp_dir / "done").is_file():
        log(f"[3/3] optimising the AQP for {cfg.aqp_epochs} x {cfg.aqp_batches} batches -> {aqp_dir}")
        acfg = AQPConfig(checkpoint=str(checkpoint), dataset="ocid", root=str(data), out=str(aqp_dir),
                         epochs=cfg.aqp_epochs, batches_per_epoch=cfg.aqp_batches,
                         lr_milestones=[max(1, cfg.aqp_epochs - 1)], val_limit=16, device=cfg.device,
                         precision=cfg.precision, resume=(aqp_dir / "state.pt").is_file())
        optimize_aqp(acfg, save=True, progress=log)
        (aqp_dir / "done").write_text("")
    return checkpoint, patch


def _read(path: Path) -> str:
    return path.read_text().strip() if path.is_file() else f"({path.name} missing)"


def run_quickstart(cfg: QuickstartConfig, log: Log = print) -> Path:
    """Run the whole demonstration; returns the report folder."""
    from .attack.evaluate import EvalConfig, evaluate
    from .fileio import atomic_write_text
    from .models.checkpoint import read_checkpoint
    from .runs import make_run_dir, save_resolved_config
    from .sim.dataset import DatasetSpec, make_dataset
    from .trials.config import SimTrialsConfig
    from .trials.session import run_sim_trials

    from .runtime.device import resolve_device
    from .runtime.precision import describe, resolve_precision

    _validate(cfg)
    if not cfg.from_scratch:   # the model files (or their one-line error) come before any work
        checkpoint, patch, card = resolve_assets(cfg)
        _require_files(checkpoint, patch)
    # every stage runs (and records) the precision resolved here, not "auto"
    cfg = replace(cfg, precision=resolve_precision(cfg.precision, resolve_device(cfg.device)))
    out = make_run_dir(cfg.out, "quickstart", "quickstart")
    save_resolved_config(out, cfg)
    log(f"precision: {describe(cfg.precision)} ({cfg.device} device)")
    start = time.perf_counter()
    if cfg.from_scratch:
        checkpoint, patch = _train_from_scratch(cfg, out, log)
        _require_files(checkpoint, patch)
        card = {"source": f"trained from scratch in {out}"}
    info = read_checkpoint(checkpoint)
    size = int(info["input_size"])

    test = out / "test-data"
    log(f"rendering {cfg.test_scenes} fresh clutter scenes of novel objects at {size}px -> {test}")
    make_dataset(DatasetSpec(kind="clutter", n=cfg.test_scenes, seed=cfg.seed, size=size, split="novel"),
                 test, workers=cfg.workers, progress=cfg.progress)

    evals = {}
    for shape in ("square", "hand"):
        log(f"\nAQP / AQP&PQGD on the test set, patch pasted in {shape} masks:")
        ecfg = EvalConfig(checkpoint=str(checkpoint), patch=str(patch), dataset="ocid", root=str(test),
                          split="all", split_mode="image", pqgd_iters=[1, cfg.pqgd_iters], mask_shape=shape,
                          out=str(out / f"eval-{shape}"), device=cfg.device, precision=cfg.precision,
                          progress=cfg.progress)
        result = evaluate(ecfg, log=log)
        evals[shape] = result.write()
        log(result.text())
        log(f"\nresults in {evals[shape]}")

    trials = {}
    methods = list(dict.fromkeys([*cfg.methods, *([RECOMMENDED_METHOD] if cfg.recommended else [])]))
    for protocol in ("nd-acc", "ch-rate"):
        run_dir = out / protocol
        log(f"\n{protocol}: {cfg.pairs if protocol == 'nd-acc' else cfg.scenes} x {cfg.trials} trials, "
            f"methods {', '.join(methods)}, safety margin {cfg.safety_margin_px} px")
        tcfg = SimTrialsConfig(protocol=protocol, checkpoint=str(checkpoint), patch=str(patch),
                               methods=methods, pairs=cfg.pairs, scenes=cfg.scenes, trials=cfg.trials,
                               pqgd_iters=cfg.pqgd_iters, safety_margin_px=cfg.safety_margin_px, seed=cfg.seed,
                               workers=cfg.workers, device=cfg.device, precision=cfg.precision,
                               save_frames=cfg.save_frames, out=str(run_dir),
                               resume=(run_dir / "trials.jsonl").is_file())
        result = run_sim_trials(tcfg, log=log)
        trials[protocol] = result["run_dir"]
        log(_read(Path(result["run_dir"]) / "table.md"))

    elapsed = time.perf_counter() - start
    atomic_write_text(out / "report.md", _report(cfg, card, checkpoint, patch, test, evals, trials, elapsed))
    log(f"\nreport: {out / 'report.md'} ({elapsed / 60:.1f} min)")
    return out


#: the quickstart's extra row: the policy this library recommends near a hand (qfaap.policy.methods)
RECOMMENDED_METHOD = "recommended"


def _figures(folder: Path, out: Path) -> list[str]:
    pics = sorted(folder.glob("*.png")) + sorted((folder / "frames").glob("*.png"))
    return [f"![{p.stem}]({p.relative_to(out).as_posix()})" for p in pics]


def _report(cfg: QuickstartConfig, card: dict, checkpoint: Path, patch: Path, test: Path, evals: dict,
            trials: dict, elapsed: float) -> str:
    out = test.parent
    lines = ["# qfaap quickstart report", "",
             f"Model `{checkpoint}`, AQP `{patch}`, {cfg.test_scenes} fresh clutter scenes of novel objects "
             f"(seed {cfg.seed}); {elapsed / 60:.1f} min in all, network precision {cfg.precision}.", ""]
    if card.get("source"):
        lines += [f"Assets: {card['source']}.", ""]
    if card.get("summary"):
        lines += [f"Recorded in its card when it was shipped: {card['summary']}.", ""]
    for shape, folder in evals.items():
        lines += [f"## Dataset evaluation, patch in {shape} masks (Tables I-VII layout)", "",
                  _read(folder / "results.md"), "", *_figures(folder, out), ""]
    names = {"nd-acc": "ND-ACC (Table VIII layout)", "ch-rate": "CH-Rate (Table IX layout)"}
    for protocol, folder in trials.items():
        lines += [f"## {names[protocol]}", "", _read(Path(folder) / "table.md"), "",
                  *_figures(Path(folder), out), ""]
    lines += [f"The trials zero the quality in the hand mask and a band of {cfg.safety_margin_px} px around it "
              "(`--safety-margin-px`; 0 is the paper's Eq. 14). " + (
                  "The row Recommended is the policy this library recommends near a hand: "
                  f"{method_description(RECOMMENDED_METHOD)}. " if cfg.recommended else "")
              + "The paper's real-robot figures: ND-ACC 13 / 15 / 88 % "
              "and CH-Rate 62 / 58 / 16 % for original / original-SZ / QFAAP. These runs are a few trials in "
              "simulation, so a difference of one or two trials is noise. For the shipped default (GR-ConvNet), "
              "docs/sim-trials.md (\"Results with the shipped default\") has the 10 x 10 tables, with and without "
              "the margin.", ""]
    return "\n".join(lines)
