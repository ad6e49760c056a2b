"""One ``sim-trials`` run: check the inputs, run the missing trials, write the tables.

A run folder holds ``run.json`` (what the trials depend on: protocol, seed,
methods, policy settings, precision, checkpoint and patch hashes; and the
shard and the numbers of units and trials), ``trials.jsonl`` (one record per
trial), ``config.yaml`` (the resolved config), the tables (``table.md``,
``table.csv``, ...), ``report/`` (the trials report of its trials, as
``qfaap trials-report``; written here, so a run from Python has it too) and
``frames/`` with ``--save-frames``. ``--resume``
reruns only what the log lacks and refuses a folder made with different
settings; the numbers of pairs, scenes and trials may grow.

Trials are fixed by (seed, index), so a study can be split: ``--shard I/N``
runs the trials whose index (position in the run, unit by unit) is I modulo
N, and :func:`merge_runs` (``--merge RUN_DIR ... --out DIR``) joins the
shards' logs into one run folder whose ``trials.jsonl`` equals the unsharded
run's, trial for trial. :func:`run_sim_trials` is the entry of ``qfaap
sim-trials``: given ``cfg.merge`` it checks the config and hands the runs to
:func:`merge_runs`.
"""

from __future__ import annotations

import json
import re
import shutil
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Callable, Sequence

from ..errors import ConfigError
from ..fileio import atomic_write_text, sha256_file, write_csv
from ..policy.config import PolicyConfig, policy_settings
from ..policy.methods import METHOD_SPECS, check_methods, method_description, method_label
from ..policy.person import TRIAL_SEGMENTERS
from ..runtime.precision import RESOLVED, check_precision
from ..sim.segment import check_segmenter
from .config import SimTrialsConfig, parse_pair_gap_cm
from .protocols import TrialContext, TrialSettings, check_protocol, make_tasks
from .runner import run_tasks
from .stats import median
from .store import TrialsError, TrialStore, read_run_json, record_line
from .tables import Table, protocol_tables

Log = Callable[[str], None]


#: the policy settings every run.json names; the others (added after runs were first recorded) are named
#: only when they differ from the default, so a run made before they existed still resumes
_FIRST_POLICY_SETTINGS = ("pqgd_iters", "safety_margin_px", "min_quality", "grasp_depth")


def _policy_settings(cfg: SimTrialsConfig) -> dict:
    """The policy settings of the trials (their precision apart: run.json records the resolved one)."""
    settings = policy_settings(cfg)
    settings.pop("precision", None)
    defaults = policy_settings(SimTrialsConfig())
    return {k: v for k, v in settings.items() if k in _FIRST_POLICY_SETTINGS or v != defaults[k]}


#: run.json keys that describe a run (its extent, its methods in words), not what its trials depend on
EXTENT_KEYS = ("shard", "units", "trials", "merged_from", "method_descriptions")
#: identity keys that older run folders lack, with the value those runs had (their pairs were laid out 6-11 cm
#: centre to centre: no pair gap)
LEGACY_IDENTITY = {"precision": "fp32", "pair_gap_cm": None}


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``"I/N"`` -> ``(I, N)`` with 0 <= I < N; None stays None. A malformed shard is a one-line error."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if not m:
        raise ConfigError(f"--shard {text!r} must be I/N with whole numbers 0 <= I < N (e.g. 0/4)")
    i, n = int(m.group(1)), int(m.group(2))
    if n < 1:
        raise ConfigError(f"--shard {text!r}: the number of shards N must be >= 1")
    if i >= n:
        raise ConfigError(f"--shard {text!r}: the index I counts from 0 and must be below N (0/{n} ... {n - 1}/{n})")
    return i, n


def shard_tasks(tasks: Sequence, shard: tuple[int, int] | None) -> list:
    """The tasks of shard ``(I, N)``: those whose index in the whole run is I modulo N (all for None)."""
    if shard is None:
        return list(tasks)
    i, n = shard
    return [t for t in tasks if t.order % n == i]


def validate(cfg: SimTrialsConfig) -> tuple[list[str], int]:
    """Check the config; returns (methods, number of units). Errors are one line naming the value."""
    if cfg.merge:
        raise ConfigError("--merge joins finished runs: run_sim_trials hands it to merge_runs, it runs no trials")
    parse_shard(cfg.shard)
    check_precision(cfg.precision)
    check_protocol(cfg.protocol)
    methods = check_methods(cfg.methods)
    PolicyConfig(**_policy_settings(cfg))   # a bad policy value is one line before anything loads
    if not cfg.checkpoint:
        raise ConfigError("sim-trials needs --checkpoint MODEL.pt (or a shipped model's name, e.g. grconvnet)")
    if not Path(cfg.checkpoint).is_file():
        raise ConfigError(f"checkpoint not found: {cfg.checkpoint}")
    if any(METHOD_SPECS[m].patch == "aqp" for m in methods):
        if not cfg.patch:
            raise ConfigError(f"method(s) {', '.join(m for m in methods if METHOD_SPECS[m].patch == 'aqp')} "
                              "need --patch AQP.png")
        if not Path(cfg.patch).is_file():
            raise ConfigError(f"patch not found: {cfg.patch}")
    check_segmenter(cfg.segmenter, cfg.onnx_model, TRIAL_SEGMENTERS)
    parse_pair_gap_cm(cfg.pair_gap_cm)
    n_units = cfg.pairs if cfg.protocol == "nd-acc" else cfg.scenes
    for name, v in (("pairs" if cfg.protocol == "nd-acc" else "scenes", n_units), ("trials", cfg.trials)):
        if v < 1:
            raise ConfigError(f"--{name} must be >= 1, got {v}")
    if cfg.protocol == "ch-rate" and not 1 <= cfg.objects_per_scene <= 20:
        raise ConfigError(f"--objects-per-scene must be within 1-20 (the trial objects), got {cfg.objects_per_scene}")
    if cfg.threads < 1:
        raise ConfigError(f"--threads must be >= 1, got {cfg.threads}")
    if cfg.workers < 0:
        raise ConfigError(f"--workers must be >= 0, got {cfg.workers}")
    if cfg.save_frames < 0:
        raise ConfigError(f"--save-frames must be >= 0, got {cfg.save_frames}")
    if cfg.retry_errors and not cfg.resume:
        raise ConfigError("--retry-errors only makes sense with --resume")
    if cfg.resume and not cfg.out:
        raise ConfigError("--resume needs --out RUN_DIR (the folder of the run to continue)")
    return methods, n_units


def with_shipped_defaults(cfg: SimTrialsConfig, log: Log = lambda s: None) -> SimTrialsConfig:
    """``cfg`` with the shipped default model as its checkpoint when it names none, and that model's AQP as
    its patch when a method pastes one and none is named (:func:`qfaap.shipped.resolve_model_files`);
    ``log`` gets a line for each default taken."""
    from ..shipped.registry import resolve_model_files

    needs_patch = any(METHOD_SPECS[m].patch == "aqp" for m in cfg.methods if m in METHOD_SPECS)
    checkpoint, patch = resolve_model_files(cfg.checkpoint, cfg.patch, needs_patch=needs_patch, log=log)
    return replace(cfg, checkpoint=checkpoint, patch=patch)


def run_identity(cfg: SimTrialsConfig, methods: list[str], precision: str = "fp32") -> dict:
    """What the trial outcomes depend on (``precision``: the resolved one); a resumed run must match it."""
    return {
        "protocol": cfg.protocol, "seed": cfg.seed, "methods": methods, "policy": _policy_settings(cfg),
        "precision": precision,
        "checkpoint_sha256": sha256_file(cfg.checkpoint) if cfg.checkpoint else None,
        "patch_sha256": sha256_file(cfg.patch) if cfg.patch else None,
        "objects_per_scene": cfg.objects_per_scene if cfg.protocol == "ch-rate" else None,
        "pair_gap_cm": pair_gap_cm(cfg),
        "segmenter": cfg.segmenter, "onnx_sha256": sha256_file(cfg.onnx_model) if cfg.segmenter == "onnx" else None,
    }


def pair_gap_cm(cfg: SimTrialsConfig) -> float | None:
    """The pair gap (cm) the run's ND-ACC trials are laid out with; None for the centre-distance layout and for
    CH-Rate (no pairs)."""
    gap = parse_pair_gap_cm(cfg.pair_gap_cm) if cfg.protocol == "nd-acc" else None
    return None if gap is None else round(100.0 * gap, 6)


def _identity_value(meta: dict, key: str):
    return meta.get(key, LEGACY_IDENTITY.get(key))


def resolved_precision(meta: dict) -> str:
    """The precision a run's trials ran with, as its ``run.json`` records it: the resolved one (fp32 or bf16;
    a run from before precisions were recorded ran fp32), never the ``auto`` its command may have said."""
    return _identity_value(meta, "precision")


def _check_resume(run_dir: Path, identity: dict, resume: bool, shard: tuple[int, int] | None = None) -> None:
    meta = run_dir / "run.json"
    log = run_dir / "trials.jsonl"
    if not resume:
        if log.exists() and log.stat().st_size > 0:
            raise TrialsError(f"{run_dir} already holds trials; pass --resume to continue it or choose another --out")
        return
    if not meta.is_file():
        if log.exists() and log.stat().st_size > 0:
            raise TrialsError(f"{run_dir} has trials but no run.json; cannot check it was made with these settings")
        return
    old = read_run_json(meta)
    diff = [k for k in identity if _identity_value(old, k) != identity[k]]
    if diff:
        k = diff[0]
        raise TrialsError(f"cannot resume {run_dir}: {k} was {_identity_value(old, k)!r}, now {identity[k]!r}")
    old_shard = tuple(old["shard"]) if old.get("shard") else None
    if old_shard != shard:
        was = "the whole run" if old_shard is None else f"shard {old_shard[0]}/{old_shard[1]}"
        now = "the whole run" if shard is None else f"shard {shard[0]}/{shard[1]}"
        raise TrialsError(f"cannot resume {run_dir}: it ran {was}, now {now}")


def _progress(rec: dict, done: int, total: int) -> str:
    unit = ("P" if rec["protocol"] == "nd-acc" else "S") + str(rec["unit"] + 1)
    head = f"[{done}/{total}] {rec['protocol']} {unit} trial {rec['trial'] + 1}"
    if rec.get("status") != "ok":
        return f"{head}: ERROR {rec.get('error')}"
    parts = []
    for m, r in rec["methods"].items():
        s = f"{method_label(m)}={r['label']}"
        if rec["protocol"] == "ch-rate":
            s += (" collision" if r.get("collision") else "") + (" lifted" if r.get("lifted") else "")
            s += f" not executed ({r['not_executed']})" if r.get("not_executed") else ""
        parts.append(s)
    return f"{head}: {', '.join(parts)} ({rec.get('seconds', 0):.1f} s)"


def _summary(records: list[dict], protocol: str) -> list[str]:
    ok = [r for r in records if r.get("status") == "ok"]
    lines = [f"trials counted: {len(ok)}, errors: {len(records) - len(ok)}"]
    if ok:
        secs = [r["seconds"] for r in ok]
        lines.append(f"seconds per trial (one worker): mean {sum(secs) / len(secs):.2f}, median {median(secs):.2f}")
        cd = [1000 * r["contact_distance"] for r in ok if r.get("contact_distance") is not None]
        if cd:
            lines.append(f"hand-object contact distance: median {median(cd):.1f} mm (0-10 mm by design)")
        mg = [r["margin_original"] for r in ok if r.get("margin_original") is not None]
        if mg:
            lines.append(f"quality margin approached - best other (original, with hand): median {median(mg):+.3f}")
    return lines


def write_tables(run_dir: Path, protocol: str, records: list[dict], methods: list[str], n_units: int
                 ) -> list[Table]:
    tables = protocol_tables(protocol, records, methods, n_units)
    md = "\n".join(t.markdown() for t in tables) + "\n" + "\n".join(f"- {s}" for s in _summary(records, protocol))
    atomic_write_text(run_dir / "table.md", md + "\n")
    names = (["table.csv", "lift.csv", "outcomes.csv", "executions.csv"] if protocol == "ch-rate"
             else ["table.csv", "outcomes.csv"])
    for name, t in zip(names, tables):
        write_csv(run_dir / name, t.csv_rows())
    return tables




def write_report(run_dir: Path, records: Sequence[dict], n_units: int | None = None, log: Log = lambda s: None):
    """The trials report of ``records`` (as ``qfaap trials-report RUN_DIR`` over those trials only), written
    to ``RUN_DIR/report/``; None, and no folder, when there is no trial to report (a shard of no trial)."""
    from .report import build_report, load_run

    if not records:
        log(f"no trials in {run_dir}: no report")
        return None
    report = build_report([load_run(run_dir, keys={r["key"] for r in records}, n_units=n_units)])
    report.write(run_dir / "report")
    return report


def check_merge(cfg: SimTrialsConfig) -> list[str]:
    """The runs a ``--merge`` config joins; with ``--shard`` or ``--resume`` it is a one-line ConfigError."""
    if cfg.shard is not None or cfg.resume:
        raise ConfigError("--merge joins finished runs; it takes neither --shard nor --resume")
    return list(cfg.merge or [])


def run_sim_trials(cfg: SimTrialsConfig, log: Log = lambda s: None) -> dict:
    """Run (or resume) a protocol, or one shard of it, and write its tables and ``report/``; returns
    ``{"run_dir", "records", "tables", "report", "ran", "seconds", "config", "precision", "shard"}``
    (``precision``: the resolved one; ``report``: the :class:`~qfaap.trials.report.Report`, None without trials).

    With ``cfg.merge`` it joins those finished runs instead (:func:`merge_runs`, after :func:`check_merge`).
    """
    from ..runtime.precision import describe

    if cfg.merge:
        return merge_runs(check_merge(cfg), cfg.out, log)
    cfg = with_shipped_defaults(cfg, log)
    methods, n_units = validate(cfg)
    shard = parse_shard(cfg.shard)
    run_dir, precision, settings, context = _open_run(cfg, methods, n_units, shard)
    store = TrialStore(run_dir / "trials.jsonl")
    store.path.touch()   # present even in a shard that holds no trial
    everything = make_tasks(cfg.protocol, n_units, cfg.trials, cfg.seed)
    tasks = shard_tasks(everything, shard)
    todo = [t for t in tasks if _needed(store.get(t.key), cfg.retry_errors)]
    part = "" if shard is None else f", shard {shard[0]}/{shard[1]}: {len(tasks)} of them"
    log(f"{cfg.protocol}: {len(everything)} trials ({n_units} {'pairs' if cfg.protocol == 'nd-acc' else 'scenes'} x "
        f"{cfg.trials}){part}, {len(tasks) - len(todo)} already in {store.path}, {len(todo)} to run "
        f"with {cfg.workers} worker(s), {describe(precision)}")
    ran, elapsed = _run_todo(cfg, todo, len(tasks), settings, store, context, log)
    keys = {t.key for t in tasks}
    records = [r for r in store.records() if r["key"] in keys]
    tables = write_tables(run_dir, cfg.protocol, records, methods, n_units)
    if ran:
        log(f"ran {ran} trial(s) in {elapsed:.1f} s: {elapsed / ran:.2f} s per trial with {cfg.workers} worker(s)")
    report = write_report(run_dir, records, n_units, log)
    return {"run_dir": run_dir, "records": records, "tables": tables, "report": report, "ran": ran,
            "seconds": elapsed, "config": asdict(cfg), "precision": precision, "shard": shard}


def _open_run(cfg: SimTrialsConfig, methods: list[str], n_units: int, shard: tuple[int, int] | None):
    """Resolve the precision, make (or check, to resume) the run folder and write its ``run.json`` and
    ``config.yaml``; returns ``(run_dir, precision, settings, context)`` (context None with workers)."""
    from ..runs import make_run_dir, save_resolved_config
    from ..runtime.device import resolve_device
    from ..runtime.precision import resolve_precision

    # resolved here, once: the workers run what run.json records (no second detection or timing in each)
    precision = resolve_precision(cfg.precision, resolve_device(cfg.device))
    run_dir = make_run_dir(cfg.out, "sim-trials", cfg.protocol)
    identity = run_identity(cfg, methods, precision)
    _check_resume(run_dir, identity, cfg.resume, shard)
    frames_dir = run_dir / "frames" if cfg.save_frames else None
    settings = TrialSettings(
        checkpoint=cfg.checkpoint, patch=cfg.patch, methods=methods,
        policy={**_policy_settings(cfg), "precision": precision},
        device=cfg.device, segmenter=cfg.segmenter, onnx_model=cfg.onnx_model,
        objects_per_scene=cfg.objects_per_scene, frames_dir=str(frames_dir) if frames_dir else None,
        save_frames=cfg.save_frames, threads=cfg.threads,
        pair_gap=parse_pair_gap_cm(cfg.pair_gap_cm) if cfg.protocol == "nd-acc" else None)
    # Loading here first turns a bad checkpoint, patch or segmenter into one error line before any worker starts.
    context = TrialContext(settings)
    if cfg.workers > 0:
        context = None   # the workers load their own; do not hold a second copy (or a CUDA context) here
    extent = {"shard": list(shard) if shard else None, "units": n_units, "trials": cfg.trials}
    # what each method does, in words: a name such as "recommended" is spelled out where its results live
    described = {"method_descriptions": {m: method_description(m) for m in methods}}
    atomic_write_text(run_dir / "run.json", json.dumps({**identity, **extent, **described}, indent=1) + "\n")
    save_resolved_config(run_dir, replace(cfg, precision=precision))
    return run_dir, precision, settings, context


def _needed(rec: dict | None, retry_errors: bool) -> bool:
    """Whether a trial with log record ``rec`` (None: not run) runs now."""
    return rec is None or (retry_errors and rec.get("status") != "ok")


def _run_todo(cfg: SimTrialsConfig, todo: list, total: int, settings: TrialSettings, store: TrialStore,
              context: TrialContext | None, log: Log) -> tuple[int, float]:
    """Run the trials ``todo`` (``total``: the run's or shard's count, for the progress lines) with the torch
    threads of ``cfg``; returns ``(trials run, seconds)``."""
    import torch

    count = [total - len(todo)]

    def on_record(rec: dict) -> None:
        count[0] += 1
        log(_progress(rec, count[0], total))

    threads = torch.get_num_threads()
    if cfg.workers == 0:
        torch.set_num_threads(cfg.threads)
    t0 = time.perf_counter()
    try:
        ran = run_tasks(todo, settings, store, workers=cfg.workers, trial_timeout=cfg.trial_timeout,
                        on_record=on_record, context=context)
    finally:
        torch.set_num_threads(threads)
    return ran, time.perf_counter() - t0


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def merge_runs(run_dirs: Sequence[str | Path], out: str | Path | None, log: Log = lambda s: None) -> dict:
    """Join the trial logs of ``run_dirs`` (the shards of one study) into the run folder ``out``.

    Refuses runs whose ``run.json`` disagree on anything the trials depend on
    (protocol, seed, methods, policy settings, precision, checkpoint, patch,
    segmenter, ...); the precision compared is the resolved one each run
    recorded (:func:`resolved_precision`), so shards whose commands said
    ``auto`` and ``fp32`` join when both ran fp32. The expected trials are
    those of the largest numbers of units and trials among the runs; missing
    trials (no record in any run) and duplicate ones (a record in more than
    one run: the first run's is kept, or the one that is not an error) are
    logged and returned. The merged ``trials.jsonl`` lists the trials in the
    run's order, so it equals an unsharded run's line for line (timings
    aside); the tables and ``report/`` are rebuilt from it. Returns
    ``{"run_dir", "records", "tables", "report", "missing", "duplicates"}``.
    """
    from ..runs import make_run_dir

    dirs, metas = _read_runs(run_dirs, out)
    keys = _check_mergeable(dirs, metas)
    ref = metas[0]
    protocol, seed = check_protocol(ref["protocol"]), int(ref["seed"])
    merged, duplicates = _join_logs(dirs)
    n_units, n_trials = _study_size(metas, merged)
    expected = [t.key for t in make_tasks(protocol, n_units, n_trials, seed)]
    missing = [k for k in expected if k not in merged]
    order = expected + sorted(k for k in merged if k not in set(expected))
    records = [merged[k] for k in order if k in merged]

    run_dir = make_run_dir(out, "sim-trials", protocol)
    target = run_dir / "trials.jsonl"
    if target.exists() and target.stat().st_size > 0:
        raise TrialsError(f"{run_dir} already holds trials; merge into a new --out folder")
    meta = {**{k: ref[k] for k in keys if k in ref}, "precision": resolved_precision(ref),
            "shard": None, "units": n_units, "trials": n_trials, "merged_from": [str(d) for d in dirs]}
    if "methods" in ref:
        meta["method_descriptions"] = {m: method_description(m) for m in ref["methods"]}
    atomic_write_text(run_dir / "run.json", json.dumps(meta, indent=1) + "\n")
    atomic_write_text(target, "".join(record_line(r) for r in records))
    _write_merged_extras(run_dir, dirs, protocol, n_units, n_trials)
    tables = write_tables(run_dir, protocol, records, list(ref["methods"]), n_units)
    _log_merge(log, target, records, expected, dirs, missing, duplicates)
    report = write_report(run_dir, records, None, log)   # as the CLI always did: the records' own units
    return {"run_dir": run_dir, "records": records, "tables": tables, "report": report, "missing": missing,
            "duplicates": duplicates}


def _read_runs(run_dirs: Sequence[str | Path], out: str | Path | None) -> tuple[list[Path], list[dict]]:
    """The folders to merge and their ``run.json``, checked: each a sim-trials run, none of them ``out``."""
    if not run_dirs:
        raise ConfigError("--merge needs at least one RUN_DIR")
    if not out:
        raise ConfigError("--merge needs --out DIR (the folder of the joined run)")
    dirs = [Path(d) for d in run_dirs]
    metas: list[dict] = []
    for d in dirs:
        if not (d / "run.json").is_file():
            raise TrialsError(f"{d} has no run.json: not a sim-trials run folder")
        if Path(out).resolve() == d.resolve():
            raise ConfigError(f"--out {out} is one of the runs to merge; choose a new folder")
        meta = read_run_json(d / "run.json")
        lacking = [k for k in ("protocol", "seed", "methods") if k not in meta]
        if lacking:
            raise TrialsError(f"{d / 'run.json'} lacks {', '.join(lacking)}: not a sim-trials run description")
        metas.append(meta)
    return dirs, metas


def _check_mergeable(dirs: list[Path], metas: list[dict]) -> list[str]:
    """Refuse runs that disagree on what their trials depend on; returns those keys (the extent apart).

    The precision is compared first, as each run resolved it; an unresolved
    one (``auto`` in a hand-made run.json) is refused, it names no arithmetic.
    """
    ref, ref_dir = metas[0], dirs[0]
    for d, meta in zip(dirs, metas):
        if resolved_precision(meta) not in RESOLVED:
            raise TrialsError(f"{d / 'run.json'} records precision {resolved_precision(meta)!r}, not the one that "
                              f"ran ({' or '.join(RESOLVED)})")
    for d, meta in zip(dirs[1:], metas[1:]):
        a, b = resolved_precision(ref), resolved_precision(meta)
        if a != b:
            raise TrialsError(f"cannot merge {d} with {ref_dir}: precision is {b!r} there but {a!r} in {ref_dir} "
                              "(as each shard resolved it; run every shard with --precision fp32 or bf16)")
    keys = list(dict.fromkeys(k for m in metas for k in m if k not in EXTENT_KEYS))
    for d, meta in zip(dirs[1:], metas[1:]):
        for k in keys:
            a, b = _identity_value(ref, k), _identity_value(meta, k)
            if a != b:
                raise TrialsError(f"cannot merge {d} with {ref_dir}: {k} is {_short(b)} there but {_short(a)} in "
                                  f"{ref_dir}")
    return keys


def _join_logs(dirs: list[Path]) -> tuple[dict[str, dict], list[str]]:
    """Every run's records by key (a key in several runs: the first, or the one that is not an error) and the
    keys found more than once."""
    merged: dict[str, dict] = {}
    duplicates: list[str] = []
    for d in dirs:
        for rec in TrialStore(d / "trials.jsonl", repair=False).records():   # none: a shard of no trial
            key = rec["key"]
            if key in merged:
                duplicates.append(key)
                if merged[key].get("status") == "ok" or rec.get("status") != "ok":
                    continue
            merged[key] = rec
    return merged, duplicates


def _study_size(metas: list[dict], merged: dict[str, dict]) -> tuple[int, int]:
    """``(units, trials)`` of the joined study: the largest any run.json names or any record reaches."""
    parsed = [tuple(int(v) for v in k.split("/")[1:]) for k in merged if k.count("/") == 2]
    n_units = max([int(m.get("units") or 0) for m in metas] + [u + 1 for u, _ in parsed] + [1])
    n_trials = max([int(m.get("trials") or 0) for m in metas] + [t + 1 for _, t in parsed] + [1])
    return n_units, n_trials


def _write_merged_extras(run_dir: Path, dirs: list[Path], protocol: str, n_units: int, n_trials: int) -> None:
    """The merged run's ``config.yaml`` (the first run's, made whole) and the shards' ``frames/`` pictures."""
    from ..config import load_config
    from ..runs import save_resolved_config

    if (dirs[0] / "config.yaml").is_file():
        cfg = load_config(SimTrialsConfig, dirs[0] / "config.yaml")
        counts = {"pairs": n_units} if protocol == "nd-acc" else {"scenes": n_units}
        save_resolved_config(run_dir, replace(cfg, shard=None, merge=[str(d) for d in dirs], out=str(run_dir),
                                              resume=False, trials=n_trials, **counts))
    for d in dirs:   # the pictures of the first --save-frames trials live in whichever shard ran them
        for png in sorted((d / "frames").glob("*.png")):
            (run_dir / "frames").mkdir(exist_ok=True)
            shutil.copy2(png, run_dir / "frames" / png.name)


def _log_merge(log: Log, target: Path, records: list[dict], expected: list[str], dirs: list[Path],
               missing: list[str], duplicates: list[str]) -> None:
    log(f"merged {len(records)} trial(s) of {len(expected)} from {len(dirs)} run(s) into {target}")
    if missing:
        log(f"missing {len(missing)} trial(s): {', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''} "
            "(rerun their shard with --resume, then merge again)")
    if duplicates:
        log(f"duplicate {len(duplicates)} trial(s) (in more than one run; one kept): {', '.join(duplicates[:10])}"
            f"{' ...' if len(duplicates) > 10 else ''}")
