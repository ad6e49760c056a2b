"""``qfaap make-dataset``: a synthetic grasp dataset rendered in the simulator."""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

EXAMPLES = """examples:
  qfaap make-dataset --kind single --n 500 --out data/sim-cornell --seed 0 --workers 2
  qfaap make-dataset --kind clutter --n 200 --out data/sim-ocid --seed 0 --verify-physics --preview
  qfaap make-dataset --kind clutter --n 400 --out data/sim-hands --seed 2 --hands 0.5   (hand-aware training data)
  qfaap make-dataset --kind single --n 500 --out data/sim-cornell-dr --randomize cornell   (Cornell-like looks)
  qfaap make-dataset --kind single --n 500 --out data/sim-dr2 --randomize-config configs/sim/randomize-cornell.yaml
then train with --dataset cornell --root data/sim-cornell or --dataset ocid --root data/sim-ocid
"""


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, epilog=EXAMPLES,
                              formatter_class=argparse.RawDescriptionHelpFormatter,
                              description="Render simulated scenes (UF850 eye-in-hand view) and label grasps "
                                          "by antipodal analysis; single objects in the Cornell layout, "
                                          "clutter in the OCID layout. Resumable; files written atomically.")
    p.add_argument("--kind", required=True, help="single (Cornell layout) or clutter (OCID layout)")
    p.add_argument("--n", type=int, required=True, help="number of scenes (indices 0..n-1)")
    p.add_argument("--out", required=True, help="output folder (empty, or this same dataset to resume)")
    p.add_argument("--seed", type=int, default=0, help="scene i is a function of (seed, i)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes")
    p.add_argument("--size", type=int, default=224, help="image size in px (the model's input size)")
    p.add_argument("--objects", default="train", help="object split: train (default), novel or all")
    p.add_argument("--hands", type=float, default=0.0, metavar="P",
                   help="share of scenes with a hand resting beside an object (0-1): only the objects the hand "
                        "does not touch are labelled, so the hand and what it touches carry no rectangle "
                        "(the data for a hand-aware model); the hand mask is written beside the image")
    p.add_argument("--hand-prob", type=float, default=0.0,
                   help="like --hands, but the object the hand touches keeps its labels (they only avoid the "
                        "hand's pixels); for pictures and hand masks, not for teaching a model about hands")
    p.add_argument("--randomize", choices=("none", "cornell"), default=None,
                   help="domain randomisation: none (default: the plain renders) or cornell (textured "
                        "or plain light tables, light, camera height/tilt/focal jitter, RGB and depth sensor "
                        "effects with depth holes; each scene's look is a function of (seed, i))")
    p.add_argument("--randomize-config", metavar="FILE.yaml", default=None,
                   help="knobs on top of the cornell preset (implies --randomize cornell); see "
                        "configs/sim/randomize-cornell.yaml for every key")
    p.add_argument("--verify-physics", action="store_true",
                   help="keep only rectangles whose free-gripper close-and-lift succeeds")
    p.add_argument("--preview", action="store_true",
                   help="also write DIR/preview.png: a clutter scene with a hand, its mask and the rectangles")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..sim._bullet import SimError
    from ..sim.dataset import DatasetSpec, make_dataset, write_preview
    from ..sim.randomize import resolve_randomization

    if args.workers < 1:
        raise SimError(f"--workers must be at least 1, got {args.workers}")
    spec = DatasetSpec(kind=args.kind, n=args.n, seed=args.seed, size=args.size, split=args.objects,
                       verify_physics=args.verify_physics, hand_prob=args.hand_prob, hands=args.hands,
                       randomize=resolve_randomization(args.randomize, args.randomize_config))
    spec.validate()
    t0 = time.perf_counter()
    stats = make_dataset(spec, args.out, workers=args.workers, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    done = [s for s in stats if not s.skipped]
    per_obj = [c for s in done for c in s.rects_per_object]
    print(f"{len(done)} scenes written, {len(stats) - len(done)} already there, to {Path(args.out)}")
    if done:
        print(f"  {wall / len(done):.2f} s per scene (wall, {args.workers} worker(s)); "
              f"{statistics.mean(s.seconds for s in done):.2f} s per scene in one worker")
        # a scene may keep no labelled object (small images prune them all): no mean to print then
        print(f"  rectangles per object: mean {statistics.mean(per_obj):.1f}, "
              f"objects without any: {sum(c == 0 for c in per_obj)} of {len(per_obj)}" if per_obj else
              "  no labelled object in these scenes")
    tried = sum(s.verify_tried for s in done)
    if tried:
        passed = sum(s.verify_passed for s in done)
        print(f"  physics check: {passed} of {tried} rectangles lifted their object ({100 * passed / tried:.0f} %)")
    if args.preview:
        path = write_preview(spec, Path(args.out) / "preview.png")
        print(f"  preview: {path}")
    return 0
