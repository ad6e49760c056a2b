#!/usr/bin/env python3
"""ND-ACC ceilings: what the best per-image change of the hand's pixels achieves, beside QFAAP.

On the same ND-ACC trials as ``qfaap sim-trials --protocol nd-acc`` (same seed,
pairs, trials: same scenes and hands), each condition changes only the
pixels inside the hand mask and then takes the ``original-sz`` decision
(quality zeroed in the hand grown by ``--margin``, argmax). The label is the
pixel under the grasp centre, as in sim-trials.

* ``original-sz`` — the frame as rendered;
* ``qfaap``       — the policy's AQP + PQGD (``--patch``, ``--pqgd-iters``);
* ``band``        — hand pixels optimised to lower the best quality in a ``--band``-px ring
                    around the zeroed region: the best a neighbourhood-term patch could do
                    on that frame (no knowledge of which object is which);
* ``oracle-suppress`` — lower the best quality everywhere except on the other object
                    (knows the object masks: an upper bound for any suppressing patch);
* ``oracle-promote``  — the same and raise the other object's best quality;
* ``repel``       — lower the best quality in the ``--band`` ring and raise the best quality
                    farther than ``--repel-distance`` px from the hand: needs no object
                    knowledge either, so a patch or a PQGD objective could do the same.

    OMP_NUM_THREADS=1 python scripts/probe_ceiling.py --pairs 10 --trials 5 --margin 8 --out runs/ceiling

Prints the outcome table (and median best quality on the approached and the
other object per condition) and writes ``trials.jsonl`` (sim-trials records,
the conditions in place of the methods), ``run.json`` and ``table.md`` to
``--out``; ``qfaap trials-report OUT`` adds the Wilson intervals and the
paired tests between conditions. Several minutes per 10 trials on one CPU
thread (the white-box conditions run ``--steps`` forward+backward passes
each). Each trial is appended to ``trials.jsonl`` as it finishes, so a killed
probe run again with the same arguments and ``--out`` continues where it
stopped (a ``run.json`` with other settings is refused); run with more
``--conditions``, it adds only the missing ones to the finished trials. ``--shard I/N`` runs
every N-th trial, so N processes share one ``--out`` (each appends whole
lines to the same log); run once more without ``--shard`` for the table of
all trials:

    for i in 0 1; do OMP_NUM_THREADS=1 python scripts/probe_ceiling.py ... --shard $i/2 --out runs/ceiling & done; wait
    python scripts/probe_ceiling.py ... --out runs/ceiling
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from qfaap.attack.ceiling import hand_pixel_attack
from qfaap.errors import ConfigError
from qfaap.fileio import atomic_write_text
from qfaap.policy.grasp_policy import dilate_mask, region_max
from qfaap.quality import ring_masks
from qfaap.shipped.registry import shipped_model
from qfaap.sim.scene import Scene
from qfaap.trials.protocols import TrialContext, TrialSettings, make_tasks
from qfaap.trials.session import parse_shard, shard_tasks
from qfaap.trials.store import TrialStore

CONDITIONS = ("original-sz", "qfaap", "band", "oracle-suppress", "oracle-promote", "repel")
#: arguments that change a trial's result; a resumed run must repeat them
RESULT_ARGS = ("checkpoint", "patch", "seed", "margin", "band", "steps", "pqgd_iters", "repel_distance")
LABELS = ("other", "approached", "table", "hand", "none")


def _parser() -> argparse.ArgumentParser:
    """The probe's flags."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None, help="grasp model (default: the shipped default's)")
    ap.add_argument("--patch", default=None, help="the AQP, read by the qfaap condition only (default: the shipped one)")
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--margin", type=int, default=8, help="safety margin (px) of the zeroed region")
    ap.add_argument("--band", type=int, default=24, help="ring width (px) of the 'band' condition")
    ap.add_argument("--steps", type=int, default=40, help="Adam steps of each white-box condition")
    ap.add_argument("--repel-distance", type=int, default=40,
                    help="px: the 'repel' condition raises the best quality beyond this distance from the hand")
    ap.add_argument("--pqgd-iters", type=int, default=5)
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=CONDITIONS)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--shard", default=None, metavar="I/N",
                    help="run only the trials whose index is I modulo N (N processes may share --out)")
    ap.add_argument("--out", required=True)
    return ap


def _parse(argv: list[str] | None) -> tuple[argparse.Namespace, tuple[int, int] | None]:
    """The parsed flags (checkpoint and patch defaulting to the shipped ones) and the ``--shard``."""
    args = _parser().parse_args(argv)
    try:
        shard = parse_shard(args.shard)
    except ConfigError as e:
        raise SystemExit(f"error: {e}") from None
    if args.checkpoint is None or args.patch is None:
        shipped = shipped_model()
        args.checkpoint = args.checkpoint or str(shipped.checkpoint)
        args.patch = args.patch or str(shipped.patch)
    return args, shard


def _trial_context(args: argparse.Namespace) -> TrialContext:
    """The sim-trials context of the probe: the policy runs original-sz, and qfaap when that condition is asked."""
    with_patch = "qfaap" in args.conditions
    settings = TrialSettings(checkpoint=args.checkpoint, patch=args.patch if with_patch else None,
                             methods=["original-sz", "qfaap"] if with_patch else ["original-sz"],
                             policy={"pqgd_iters": args.pqgd_iters, "safety_margin_px": args.margin})
    return TrialContext(settings)


class _Inputs(NamedTuple):
    """What every condition of one trial reads from its observed frame."""

    #: the frame as a 1×3×H×W tensor in [0, 1]
    x: torch.Tensor
    #: the hand as a 1×1×H×W bool mask
    hand: torch.Tensor
    #: the pixels of the approached object and of the other objects (H×W bool arrays)
    approached: np.ndarray
    other: np.ndarray
    #: per white-box condition, its (suppress, promote) regions
    regions: dict[str, tuple[torch.Tensor, torch.Tensor | None]]


def _inputs(args: argparse.Namespace, obs, device: torch.device) -> _Inputs:
    """The frame, the hand, the objects' pixels and the white-box conditions' regions of one observation."""
    seg = obs.frame.seg
    other = np.isin(seg, [b for b in obs.bodies if b != obs.approached])
    x = torch.from_numpy(obs.frame.rgb).float().permute(2, 0, 1).unsqueeze(0).div(255).to(device)
    hand = torch.from_numpy(obs.mask).to(device).view(1, 1, *obs.mask.shape)
    zero = dilate_mask(hand, args.margin)
    outside = ~zero
    other_t = torch.from_numpy(other).to(device).view_as(hand)
    ring = ring_masks(zero, args.band)
    regions = {"band": (ring, None),
               "repel": (ring, outside & ~dilate_mask(hand, args.repel_distance)),
               "oracle-suppress": (outside & ~other_t, None),
               "oracle-promote": (outside & ~other_t, outside & other_t)}
    return _Inputs(x=x, hand=hand, approached=seg == obs.approached, other=other, regions=regions)


def _new_record(task, obs, done: dict | None) -> dict:
    """The trial's record laid out as a sim-trials one (conditions as methods), so `qfaap trials-report` reads it."""
    return {"key": task.key, "protocol": task.protocol, "unit": task.unit, "trial": task.trial, "seed": task.seed,
            "status": "ok", "objects": obs.objects, "approached": obs.bodies[obs.approached],
            "contact_distance": obs.hand.contact_distance, "methods": dict(done["methods"]) if done else {}}


def _run_condition(args: argparse.Namespace, ctx: TrialContext, cond: str, task, obs, inp: _Inputs) -> dict:
    """One condition on the observed frame: its grasp's label and the best quality on each object."""
    policy, f = ctx.policy, obs.frame
    if cond in ("original-sz", "qfaap"):
        o = policy.run(f.rgb, f.depth, obs.mask, methods=[cond])[cond]
    else:
        suppress, promote = inp.regions[cond]
        xa = hand_pixel_attack(policy.model, inp.x, inp.hand, suppress, promote, steps=args.steps,
                               generator=torch.Generator().manual_seed(task.seed * 7919 + task.order))
        o = policy.run(xa, f.depth, obs.mask, methods=["original-sz"])["original-sz"]
    lab = TrialContext.label_grasp(o, f.seg, obs.hand.body, obs.approached, obs.bodies, [], "nd-acc")["label"]
    return {"label": lab, "q_approached": region_max(o.quality_raw, inp.approached),
            "q_other": region_max(o.quality_raw, inp.other) if inp.other.any() else math.nan}


def _run_trial(args: argparse.Namespace, ctx: TrialContext, task, done: dict | None) -> dict:
    """The conditions of ``task`` not yet in its logged record ``done`` (all without one); returns the record."""
    # a run with more --conditions adds only the missing ones to a finished trial (same scene, same hand)
    todo = [c for c in args.conditions if done is None or c not in done["methods"]]
    started = time.perf_counter()
    with Scene(ctx.size, with_robot=False) as sc:
        obs = ctx.observe(sc, task)
    inp = _inputs(args, obs, ctx.policy.device)
    rec = _new_record(task, obs, done)
    for cond in todo:
        rec["methods"][cond] = _run_condition(args, ctx, cond, task, obs, inp)
    rec["seconds"] = round(time.perf_counter() - started + (done["seconds"] if done else 0.0), 2)
    return rec


def main(argv: list[str] | None = None) -> int:
    """Run (or continue) the probe's trials in ``--out``, print each, then the table; returns 0."""
    args, shard = _parse(argv)
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = open_log(out, args)
    ctx = _trial_context(args)
    records = []
    for task in shard_tasks(make_tasks("nd-acc", args.pairs, args.trials, args.seed), shard):
        done = store.get(task.key)
        if done is not None and set(args.conditions) <= set(done["methods"]):
            records.append(done)
            continue
        rec = _run_trial(args, ctx, task, done)
        store.append(rec)
        records.append(rec)
        print(task.key, "  ".join(f"{c}:{rec['methods'][c]['label']}" for c in args.conditions), flush=True)
    table = summarise(records, args)
    if shard is None:   # a shard's table covers its own trials only; the run without --shard writes the table
        atomic_write_text(out / "table.md", table)
    print(table)
    return 0


def open_log(out: Path, args) -> TrialStore:
    """The probe's trial log in ``out``; a folder made with other result-changing arguments is refused.

    ``run.json`` is laid out like a sim-trials run's (so ``qfaap trials-report`` reads the folder), with the
    probe's own settings under ``probe``.
    """
    settings = {k: getattr(args, k) for k in RESULT_ARGS}
    meta = out / "run.json"
    methods = list(args.conditions)
    if meta.exists():
        previous = json.loads(meta.read_text())
        old = previous.get("probe", {})
        # conditions added by a later run join those already in the log, so trials-report lists them all
        methods = [c for c in CONDITIONS if c in set(previous.get("methods", [])) | set(methods)]
        changed = [k for k in RESULT_ARGS if old.get(k) != settings[k]]
        if changed:
            raise SystemExit(f"error: {out} holds a probe run with other settings ({', '.join(changed)}); "
                             "use another --out")
    atomic_write_text(meta, json.dumps({
        "protocol": "nd-acc", "seed": args.seed, "methods": methods,
        "policy": {"pqgd_iters": args.pqgd_iters, "safety_margin_px": args.margin}, "probe": settings},
        indent=1) + "\n")
    return TrialStore(out / "trials.jsonl")


def _median_finite(values) -> float:
    """Median of the finite values; a NaN (no other object in view) is stored as null in trials.jsonl."""
    vals = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return statistics.median(vals) if vals else math.nan


def summarise(records: list[dict], args) -> str:
    n = len(records)
    lines = [f"ND-ACC ceilings, {n} trials (seed {args.seed}), safety margin {args.margin} px, "
             f"band {args.band} px, {args.steps} steps", "",
             "| Condition | " + " | ".join(LABELS) + " | median Q approached | median Q other |",
             "|---" * (len(LABELS) + 3) + "|"]
    for cond in args.conditions:
        rs = [r["methods"][cond] for r in records]
        counts = [sum(r["label"] == lab for r in rs) for lab in LABELS]
        qa, qo = (_median_finite(r[key] for r in rs) for key in ("q_approached", "q_other"))
        lines.append(f"| {cond} | " + " | ".join(f"{c} ({100 * c / n:.0f}%)" for c in counts)
                     + f" | {qa:.3f} | {qo:.3f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
