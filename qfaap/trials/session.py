"""One ``sim-trials`` run: check the inputs, run the missing trials, write the tables.

A run folder holds ``run.json`` (what the trials depend on: protocol, seed,
methods, policy settings, checkpoint and patch hashes), ``trials.jsonl`` (one
record per trial), ``config.yaml`` (the resolved config), the tables
(``table.md``, ``table.csv``, ...) and ``frames/`` with ``--save-frames``.
``--resume`` reruns only what the log lacks and refuses a folder made with
different settings; the numbers of pairs, scenes and trials may grow.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

from ..errors import ConfigError
from ..fileio import atomic_write_text, write_csv
from ..policy import METHOD_SPECS, PolicyConfig, check_methods
from .config import SimTrialsConfig
from .protocols import TrialContext, TrialSettings, check_protocol, make_tasks
from .runner import run_tasks
from .store import TrialsError, TrialStore
from .tables import Table, method_label, protocol_tables

Log = Callable[[str], None]


def _sha256(path: str | None) -> str | None:
    if path is None:
        return None
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


#: policy settings added after runs were first recorded: run.json names them only when they differ from
#: the default, so a run made before they existed still resumes
_LATER_POLICY_SETTINGS = ("clearance_mm", "candidates", "candidate_spacing_px", "adjacent_height_mm",
                          "adjacent_jump_mm", "adjacent_touch_mm")


def _policy_settings(cfg: SimTrialsConfig) -> dict:
    out = {"pqgd_iters": cfg.pqgd_iters, "safety_margin_px": cfg.safety_margin_px, "min_quality": cfg.min_quality,
           "grasp_depth": cfg.grasp_depth}
    defaults = SimTrialsConfig()
    out.update({k: getattr(cfg, k) for k in _LATER_POLICY_SETTINGS if getattr(cfg, k) != getattr(defaults, k)})
    return out


def validate(cfg: SimTrialsConfig) -> tuple[list[str], int]:
    """Check the config; returns (methods, number of units). Errors are one line naming the value."""
    check_protocol(cfg.protocol)
    methods = check_methods(cfg.methods)
    PolicyConfig(**_policy_settings(cfg))   # a bad policy value is one line before anything loads
    if not cfg.checkpoint:
        raise ConfigError("sim-trials needs --checkpoint MODEL.pt")
    if not Path(cfg.checkpoint).is_file():
        raise ConfigError(f"checkpoint not found: {cfg.checkpoint}")
    if any(METHOD_SPECS[m].patch == "aqp" for m in methods):
        if not cfg.patch:
            raise ConfigError(f"method(s) {', '.join(m for m in methods if METHOD_SPECS[m].patch == 'aqp')} "
                              "need --patch AQP.png")
        if not Path(cfg.patch).is_file():
            raise ConfigError(f"patch not found: {cfg.patch}")
    if cfg.segmenter not in ("sim", "skin", "onnx"):
        raise ConfigError(f"unknown hand segmenter {cfg.segmenter!r}; use sim, skin or onnx")
    if cfg.segmenter == "onnx":
        if not cfg.onnx_model:
            raise ConfigError("--segmenter onnx needs --onnx-model MODEL.onnx")
        if not Path(cfg.onnx_model).is_file():
            raise ConfigError(f"ONNX hand-segmentation model not found: {cfg.onnx_model}")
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


def run_identity(cfg: SimTrialsConfig, methods: list[str]) -> dict:
    """What the trial outcomes depend on; a resumed run must match it."""
    return {
        "protocol": cfg.protocol, "seed": cfg.seed, "methods": methods, "policy": _policy_settings(cfg),
        "checkpoint_sha256": _sha256(cfg.checkpoint), "patch_sha256": _sha256(cfg.patch) if cfg.patch else None,
        "objects_per_scene": cfg.objects_per_scene if cfg.protocol == "ch-rate" else None,
        "segmenter": cfg.segmenter, "onnx_sha256": _sha256(cfg.onnx_model) if cfg.segmenter == "onnx" else None,
    }


def _check_resume(run_dir: Path, identity: dict, resume: bool) -> None:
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
    try:
        old = json.loads(meta.read_text())
    except json.JSONDecodeError:
        raise TrialsError(f"{meta} is not valid JSON") from None
    diff = [k for k in identity if old.get(k) != identity[k]]
    if diff:
        k = diff[0]
        raise TrialsError(f"cannot resume {run_dir}: {k} was {old.get(k)!r}, now {identity[k]!r}")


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
        secs = sorted(r["seconds"] for r in ok)
        lines.append(f"seconds per trial (one worker): mean {sum(secs) / len(secs):.2f}, "
                     f"median {secs[len(secs) // 2]:.2f}")
        cd = sorted(1000 * r["contact_distance"] for r in ok if r.get("contact_distance") is not None)
        if cd:
            lines.append(f"hand-object contact distance: median {cd[len(cd) // 2]:.1f} mm (0-10 mm by design)")
        mg = sorted(r["margin_original"] for r in ok if r.get("margin_original") is not None)
        if mg:
            lines.append(f"quality margin approached - best other (original, with hand): median "
                         f"{mg[len(mg) // 2]:+.3f}")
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


def run_sim_trials(cfg: SimTrialsConfig, log: Log = lambda s: None) -> dict:
    """Run (or resume) a protocol; returns ``{"run_dir", "records", "tables", "ran", "seconds"}``."""
    from ..runs import make_run_dir, save_resolved_config

    methods, n_units = validate(cfg)
    run_dir = make_run_dir(cfg.out, "sim-trials", cfg.protocol)
    identity = run_identity(cfg, methods)
    _check_resume(run_dir, identity, cfg.resume)
    frames_dir = run_dir / "frames" if cfg.save_frames else None
    settings = TrialSettings(
        checkpoint=cfg.checkpoint, patch=cfg.patch, methods=methods, policy=_policy_settings(cfg),
        device=cfg.device, segmenter=cfg.segmenter, onnx_model=cfg.onnx_model,
        objects_per_scene=cfg.objects_per_scene, frames_dir=str(frames_dir) if frames_dir else None,
        save_frames=cfg.save_frames, threads=cfg.threads)
    # Loading here first turns a bad checkpoint, patch or segmenter into one error line before any worker starts.
    context = TrialContext(settings)
    if cfg.workers > 0:
        context = None   # the workers load their own; do not hold a second copy (or a CUDA context) here
    atomic_write_text(run_dir / "run.json", json.dumps(identity, indent=1) + "\n")
    save_resolved_config(run_dir, cfg)
    store = TrialStore(run_dir / "trials.jsonl")
    tasks = make_tasks(cfg.protocol, n_units, cfg.trials, cfg.seed)

    def needed(key: str) -> bool:
        rec = store.get(key)
        return rec is None or (cfg.retry_errors and rec.get("status") != "ok")

    todo = [t for t in tasks if needed(t.key)]
    log(f"{cfg.protocol}: {len(tasks)} trials ({n_units} {'pairs' if cfg.protocol == 'nd-acc' else 'scenes'} x "
        f"{cfg.trials}), {len(tasks) - len(todo)} already in {store.path}, {len(todo)} to run "
        f"with {cfg.workers} worker(s)")
    count = [len(tasks) - len(todo)]

    def on_record(rec: dict) -> None:
        count[0] += 1
        log(_progress(rec, count[0], len(tasks)))

    import torch

    threads = torch.get_num_threads()
    if cfg.workers == 0:
        torch.set_num_threads(cfg.threads)
    t0 = time.perf_counter()
    try:
        ran = run_tasks(todo, settings, store, workers=cfg.workers, trial_timeout=cfg.trial_timeout,
                        on_record=on_record, context=context)
    finally:
        torch.set_num_threads(threads)
    elapsed = time.perf_counter() - t0
    keys = {t.key for t in tasks}
    records = [r for r in store.records() if r["key"] in keys]
    tables = write_tables(run_dir, cfg.protocol, records, methods, n_units)
    if ran:
        log(f"ran {ran} trial(s) in {elapsed:.1f} s: {elapsed / ran:.2f} s per trial with {cfg.workers} worker(s)")
    return {"run_dir": run_dir, "records": records, "tables": tables, "ran": ran, "seconds": elapsed,
            "config": asdict(cfg)}
