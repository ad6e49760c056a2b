"""The ceiling of `recommended`'s usefulness on ND-ACC: its search given the simulator's own free-object map.

Renders ND-ACC trials as ``sim-trials`` does (same seed, layouts and hands) and runs ``recommended`` twice per
trial: as it is, reading the scene from depth and the hand mask, and with the scene reading's free objects
replaced by the truth (the visible pixels of the objects the simulator has further than 1 cm from the hand,
off the hand mask). The rest of the search is unchanged: best quality first, each grasp's robot end checked
in 3D against the hand and its fingers against the scene. Over the trials with a free object it prints, for
each reading, how often the grasp lies on a free object, how often there is no grasp, and why.

    OMP_NUM_THREADS=1 python scripts/probe_free_oracle.py --pairs 10 --trials 10 --seed 0
"""

from __future__ import annotations

import argparse
import collections
from dataclasses import replace

import numpy as np

from qfaap.shipped.registry import shipped_model
from qfaap.sim.scene import Scene
from qfaap.trials.config import SimTrialsConfig, parse_pair_gap_cm
from qfaap.trials.protocols import TrialContext, TrialSettings, TrialTask, free_objects

METHOD = "recommended"


def _why(reason: str | None) -> str:
    """A refusal's kind, without its numbers (qfaap.policy.grasp_policy's reasons)."""
    reason = reason or ""
    if reason.startswith("none of"):
        return "no grasp clears the hand and the scene"
    if "min_quality" in reason:
        return "free pixels, none above min_quality"
    return reason.split(":")[0]


def run_trial(ctx: TrialContext, sc: Scene, task: TrialTask) -> dict[str, str] | None:
    """``{"reading": outcome, "truth": outcome}`` of one trial (None: it has no free object); an outcome is
    ``free object``, ``other`` or ``no grasp: <why>``."""
    obs = ctx.observe(sc, task)
    free_ids = set(free_objects(obs.bodies, obs.approached, obs.hand.adjacent))
    free_bodies = [b for b, oid in obs.bodies.items() if oid in free_ids]
    if not free_bodies:
        return None
    f = obs.frame
    truth_free = np.isin(f.seg, free_bodies) & ~obs.mask
    policy = ctx.policy
    read = policy._read
    out = {}
    for name in ("reading", "truth"):
        if name == "truth":
            policy._read = lambda *a, **k: replace(read(*a, **k), free=truth_free)
        try:
            o = policy.run(f.rgb, f.depth, obs.mask, intrinsics=f.intrinsics, T_base_cam=f.T_world_cam,
                           methods=[METHOD])[METHOD]
        finally:
            policy._read = read
        if o.grasp is None:
            out[name] = f"no grasp: {_why(o.no_grasp_reason)}"
        else:
            r, c = int(round(o.grasp[1])), int(round(o.grasp[0]))
            out[name] = "free object" if f.seg[r, c] in free_bodies else "other"
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0, help="layouts and hands (0 is the published runs' seed)")
    args = ap.parse_args(argv)
    sm = shipped_model()
    ctx = TrialContext(TrialSettings(str(sm.checkpoint), str(sm.patch), [METHOD], policy={"pqgd_iters": 5},
                                     pair_gap=parse_pair_gap_cm(SimTrialsConfig().pair_gap_cm)))
    counts = {"reading": collections.Counter(), "truth": collections.Counter()}
    for p in range(args.pairs):
        for t in range(args.trials):
            with Scene(ctx.size) as sc:   # a fresh scene per trial, as a trial of sim-trials has
                got = run_trial(ctx, sc, TrialTask("nd-acc", p, t, args.seed))
            for name, outcome in (got or {}).items():
                counts[name][outcome] += 1
    n = sum(counts["reading"].values())
    print(f"{METHOD}, ND-ACC seed {args.seed}, {args.pairs} x {args.trials}: {n} trials with a free object")
    for name, c in counts.items():
        parts = ", ".join(f"{k} {v}" for k, v in c.most_common())
        print(f"  {name:8s} free object {c['free object']}/{n} ({100 * c['free object'] / max(n, 1):.0f} %): {parts}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
