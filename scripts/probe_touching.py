"""What the recommended methods' scene reading calls touching, against the simulator's contact truth.

Renders ND-ACC trials (the hand within 1 cm of the approached object, the other object 10 cm from it) and reads
each frame with :func:`qfaap.policy.reading.read_scene` at each ``--touch-mm`` x ``--gap-mm`` setting. Per
setting it prints, over the visible objects: those the simulator has within 1 cm of the hand that the reading
leaves free (the dangerous side), and those further than 1 cm that it calls touching (lost grasps), with their
true distances. Only the depth image, the hand mask and the intrinsics reach the reading; the segmentation and
the simulator's distances only score it.

    OMP_NUM_THREADS=1 python scripts/probe_touching.py --pairs 10 --trials 10 --seed 7 --touch-mm 10 15
"""

from __future__ import annotations

import argparse
import itertools
import sys

import numpy as np

from qfaap.policy.config import PolicyConfig
from qfaap.policy.reading import read_scene
from qfaap.shipped.registry import shipped_model
from qfaap.sim.scene import Scene
from qfaap.trials.config import SimTrialsConfig, parse_pair_gap_cm
from qfaap.trials.protocols import TrialContext, TrialSettings, make_tasks

TRUTH_M = 0.01     # the simulator's "touching": within 1 cm of a hand link (sim.hand)


def collect(pairs: int, trials: int, seed: int) -> list[dict]:
    """Each trial's frame, hand mask and per visible object its true distance to the hand (m)."""
    sm = shipped_model()   # only its input size matters here: the network rates the bare objects once
    gap = parse_pair_gap_cm(SimTrialsConfig().pair_gap_cm)    # the layout of sim-trials (the published runs)
    ctx = TrialContext(TrialSettings(checkpoint=str(sm.checkpoint), patch=None, methods=["original"], policy={},
                                     pair_gap=gap))
    frames = []
    for task in make_tasks("nd-acc", pairs, trials, seed):
        with Scene(ctx.size, with_robot=False) as sc:
            obs = ctx.observe(sc, task)
            f = obs.frame
            dist = {b: obs.hand.distance_to(b, 0.2) for b in obs.bodies if (f.seg == b).any()}
        frames.append({"key": f"P{task.unit + 1} t{task.trial + 1}", "depth": f.depth, "rgb": f.rgb,
                       "T_world_cam": f.T_world_cam,
                       "mask": np.asarray(obs.mask, dtype=bool), "intrinsics": f.intrinsics, "seg": f.seg,
                       "distance": dist})
    return frames


def score(frames: list[dict], touch_mm: float, gap_mm: float) -> tuple[list[str], list[str]]:
    """One row (missed touching, lost free, trials whose free object is all lost) and the lost objects."""
    cfg = PolicyConfig()
    missed = touching = lost = free = 0
    lost_list, missed_list = [], []
    for fr in frames:
        r = read_scene(fr["depth"], fr["mask"], fr["intrinsics"], free=True,
                       object_height_m=cfg.safeguard_object_height_mm / 1000.0, touch_m=touch_mm / 1000.0,
                       gap_m=gap_mm / 1000.0, clearance_m=cfg.safeguard_clearance_mm / 1000.0)
        for body, d in fr["distance"].items():
            pix = (fr["seg"] == body) & r.objects
            if not pix.any():
                continue
            called = (r.touching & pix).sum() / pix.sum() > 0.5
            if d <= TRUTH_M:
                touching += 1
                missed += not called
                if not called:
                    missed_list.append(f"{fr['key']} ({1000 * d:.1f} mm)")
            else:
                free += 1
                if called:
                    lost += 1
                    lost_list.append(f"{fr['key']} ({1000 * d:.1f} mm)")
    return [f"{touch_mm:g}", f"{gap_mm:g}", f"{missed}/{touching}", f"{lost}/{free}"], lost_list, missed_list


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--seed", type=int, default=7, help="layouts and hands (0 is the published runs' seed)")
    ap.add_argument("--touch-mm", type=float, nargs="+", default=[PolicyConfig().safeguard_touch_mm])
    ap.add_argument("--gap-mm", type=float, nargs="+", default=[PolicyConfig().safeguard_gap_mm])
    ap.add_argument("--list", action="store_true", help="list the free objects each setting calls touching")
    args = ap.parse_args(argv)
    frames = collect(args.pairs, args.trials, args.seed)
    head = ["touch mm", "gap mm", "touching objects left free", "free objects called touching"]
    print(f"scene reading on {len(frames)} ND-ACC trials (seed {args.seed}, {args.pairs} pairs x {args.trials} "
          "trials)\n")
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    lists = []
    for touch, gap in itertools.product(args.touch_mm, args.gap_mm):
        row, lost, missed = score(frames, touch, gap)
        print("| " + " | ".join(row) + " |")
        lists.append((touch, gap, lost, missed))
    if args.list:
        for touch, gap, lost, missed in lists:
            print(f"\ntouch {touch:g} mm, gap {gap:g} mm: touching left free: " + ", ".join(missed))
            print("  free called touching: " + ", ".join(lost))
    return 0


if __name__ == "__main__":
    sys.exit(main())
