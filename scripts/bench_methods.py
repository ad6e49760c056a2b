#!/usr/bin/env python3
"""Seconds per frame of each policy method alone, on the simulator's ND-ACC frames with the hand.

For the comparison table of the safeguards (docs/sim-trials.md): a trial runs
all its methods in one batch, so its record cannot say what one method costs
by itself. This script renders ``--frames`` ND-ACC trial frames (seed, pair
and trial as ``sim-trials``), then times ``policy.run(methods=[m])`` for each
method, round-robin over the methods so that load drift hits them alike, and
prints the median seconds per frame (after one untimed warm-up call per
method). ``--clearance-mm`` times the methods with the gripper clearance.

    OMP_NUM_THREADS=2 python scripts/bench_methods.py --frames 10 --threads 2
    python scripts/bench_methods.py --quick      # a tiny check that it runs, not a measurement
"""

from __future__ import annotations

import argparse
import statistics
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None, help="model (default: the shipped one)")
    ap.add_argument("--patch", default=None, help="AQP (default: the shipped model's)")
    ap.add_argument("--methods", nargs="+", default=["original", "original-sz", "qfaap", "noise-sz", "adjacent-sz",
                                                     "qfaap-adjacent-sz"])
    ap.add_argument("--frames", type=int, default=10, help="ND-ACC frames (pair p, trial t for p, t < 10)")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per method and frame")
    ap.add_argument("--pqgd-iters", type=int, default=5)
    ap.add_argument("--clearance-mm", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="2 frames, 1 repeat, PQGD N = 1")
    a = ap.parse_args(argv)

    import torch

    from qfaap.shipped.registry import shipped_model
    from qfaap.sim.scene import Scene
    from qfaap.trials.protocols import TrialContext, TrialSettings, TrialTask

    torch.set_num_threads(a.threads)
    if a.quick:
        a.frames, a.repeats, a.pqgd_iters = 2, 1, 1
    shipped = shipped_model()
    ckpt = a.checkpoint or str(shipped.checkpoint)
    patch = a.patch or str(shipped.patch)
    ctx = TrialContext(TrialSettings(ckpt, patch, list(a.methods), device=a.device,
                                     policy={"pqgd_iters": a.pqgd_iters, "clearance_mm": a.clearance_mm}))
    frames = []
    for i in range(a.frames):
        with Scene(ctx.size) as sc:
            obs = ctx.observe(sc, TrialTask("nd-acc", i % 10, i // 10, a.seed))
        frames.append(obs)
    times: dict[str, list[float]] = {m: [] for m in a.methods}
    for obs in frames:
        f = obs.frame

        def call(methods):
            ctx.policy.run(f.rgb, f.depth, obs.mask, intrinsics=f.intrinsics, T_base_cam=f.T_world_cam,
                           methods=methods)

        for m in a.methods:   # warm-up
            call([m])
        for _ in range(a.repeats):
            for m in a.methods:
                t = time.perf_counter()
                call([m])
                times[m].append(time.perf_counter() - t)
    print(f"seconds per frame, each method alone ({len(frames)} ND-ACC frames x {a.repeats}, PQGD N={a.pqgd_iters}, "
          f"clearance {a.clearance_mm:g} mm, {a.device}, {a.threads} thread(s)):")
    for m, v in times.items():
        print(f"  {m:20s} median {statistics.median(v):.3f}  min {min(v):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
