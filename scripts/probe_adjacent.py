"""What the touched-object exclusion (adjacent-sz) grows over, against the simulator's contact truth.

Renders the ND-ACC trials (the hand within 1 cm of the approached object) and
grows the region of :func:`qfaap.policy.tabletop.adjacent_region` from each hand
mask, once without and once per ``--seed-depth`` gate (mm; see
:func:`qfaap.policy.tabletop.touching_seeds`). For each setting it prints:

* how much of the approached object the region covers (median, and the share
  of trials with at least 90 % and 50 % covered);
* the objects within 1 cm of the hand that the region misses (under 50 % of
  their visible pixels covered): the dangerous side;
* the trials with a free object (more than 1 cm from the hand) that the region
  leaves alone (at most 10 % covered): what the policy can still grasp.

Only the depth image, the hand mask and the intrinsics reach the growth; the
segmentation and contact truth only score it.

    OMP_NUM_THREADS=1 python scripts/probe_adjacent.py --pairs 10 --trials 4 --seed-depth 5 10 20
"""

from __future__ import annotations

import argparse
import statistics
import sys

import numpy as np

from qfaap.policy.tabletop import adjacent_region
from qfaap.shipped.registry import shipped_model
from qfaap.sim.scene import Scene
from qfaap.trials.protocols import TrialContext, TrialSettings, make_tasks


def score(frames: list[dict], seed_depth: float | None) -> list[str]:
    """One table row: coverage of the approached object, missed touching objects, free objects kept."""
    cover, missed, touching, kept, with_free = [], 0, 0, 0, 0
    for fr in frames:
        grown = adjacent_region(fr["depth"], fr["mask"], fr["intrinsics"], seed_depth=seed_depth)
        seg = fr["seg"]

        def share(body: int) -> float:
            pix = seg == body
            return float((grown & pix).sum() / pix.sum()) if pix.any() else float("nan")

        cover.append(share(fr["approached"]))
        for b in set(fr["adjacent"]) | {fr["approached"]}:
            if (seg == b).any():
                touching += 1
                missed += share(b) < 0.5
        free = [b for b in fr["bodies"] if b not in fr["adjacent"] and b != fr["approached"] and (seg == b).any()]
        if free:
            with_free += 1
            kept += all(share(b) <= 0.1 for b in free)
    n = len(cover)
    return ["off" if seed_depth is None else f"{1000 * seed_depth:g} mm", f"{statistics.median(cover):.3f}",
            f"{100 * sum(c >= 0.9 for c in cover) / n:.0f} %", f"{100 * sum(c >= 0.5 for c in cover) / n:.0f} %",
            f"{missed}/{touching}", f"{kept}/{with_free}"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seed-depth", type=float, nargs="*", default=[5.0, 10.0, 20.0],
                    help="mm: the seed depth gates to compare with no gate")
    args = ap.parse_args(argv)
    if any(not d >= 0 for d in args.seed_depth):
        ap.error(f"--seed-depth values must be >= 0 mm, got {args.seed_depth}")

    sm = shipped_model()   # only its input size matters here: the network is not run
    ctx = TrialContext(TrialSettings(checkpoint=str(sm.checkpoint), patch=None, methods=["original-sz"], policy={}))
    frames = []
    for task in make_tasks("nd-acc", args.pairs, args.trials, args.seed):
        with Scene(ctx.size, with_robot=False) as sc:
            obs = ctx.observe(sc, task)
        f = obs.frame
        frames.append({"depth": f.depth, "mask": np.asarray(obs.mask, dtype=bool), "intrinsics": f.intrinsics,
                       "seg": f.seg, "approached": obs.approached, "bodies": list(obs.bodies),
                       "adjacent": list(obs.hand.adjacent)})
    head = ["seed depth gate", "approached covered (median)", ">= 90 % covered", ">= 50 % covered",
            "touching objects missed", "trials with a free object kept"]
    rows = [score(frames, None)] + [score(frames, d / 1000.0) for d in args.seed_depth]
    print(f"adjacent-sz growth on {len(frames)} ND-ACC trials (seed {args.seed}, {args.pairs} pairs x "
          f"{args.trials} trials)\n")
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for r in rows:
        print("| " + " | ".join(r) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
