"""Time ``make-dataset`` per scene and count labels: python scripts/bench_sim.py [--n-single 20 --n-clutter 10].

Prints seconds per scene (one worker), rectangles per object, and the share
of rectangles that pass the free-gripper physics check.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

from qfaap.sim.dataset import DatasetSpec, make_dataset


def run(kind: str, n: int, verify: bool, seed: int) -> None:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        stats = make_dataset(DatasetSpec(kind=kind, n=n, seed=seed, verify_physics=verify), out, progress=False)
        wall = time.perf_counter() - t0
    per = [c for s in stats for c in s.rects_per_object]
    tried = sum(s.verify_tried for s in stats)
    passed = sum(s.verify_passed for s in stats)
    line = (f"{kind:7s} verify={verify!s:5s} n={n}: {wall / n:.2f} s/scene, objects/scene "
            f"{statistics.mean(s.objects for s in stats):.1f}, rects/object mean {statistics.mean(per):.2f} "
            f"median {statistics.median(per):.0f}, objects without rects {sum(c == 0 for c in per)}/{len(per)}")
    if tried:
        line += f", physics pass {passed}/{tried} = {100 * passed / tried:.0f} %"
    print(line, flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-single", type=int, default=20)
    ap.add_argument("--n-clutter", type=int, default=10)
    ap.add_argument("--n-clutter-verify", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    run("single", a.n_single, False, a.seed)
    run("single", a.n_single, True, a.seed)
    run("clutter", a.n_clutter, False, a.seed)
    if a.n_clutter_verify:
        run("clutter", a.n_clutter_verify, True, a.seed)


if __name__ == "__main__":
    main()
