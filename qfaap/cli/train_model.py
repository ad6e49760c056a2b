"""``qfaap train-model``: train a network of the zoo (the paper's setup by default).

Examples::

    qfaap train-model --config configs/train/grconvnet_cornell.yaml --root data/cornell
    qfaap train-model --dataset jacquard --root data/jacquard --model tf_grasp --out runs/tf_jacquard
    qfaap train-model --config configs/train/grconvnet_cornell.yaml --root data/cornell \\
        --out runs/gr --resume
    qfaap train-model --config configs/train/grconvnet_sim.yaml --dataset ocid --root data/sim/clutter800 \\
        --mix cornell:data/cornell:8
    torchrun --nproc-per-node 4 -m qfaap train-model --config configs/train/grconvnet_jacquard.yaml \\
        --root data/jacquard
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers, name: str, help_text: str) -> None:
    from ..config import add_config_args
    from ..training.config import TrainConfig

    p = subparsers.add_parser(
        name, help=help_text,
        description=f"{help_text}. Settings come from --config FILE (YAML), then from the flags below. "
                    "Under torchrun the run uses DistributedDataParallel.",
    )
    add_config_args(p, TrainConfig)
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last.pt (model, optimiser, RNG, sampler position)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..config import config_from_args
    from ..runtime.distributed import cleanup_distributed
    from ..training.config import TrainConfig
    from ..training.loop import train

    cfg = config_from_args(TrainConfig, args)
    try:
        summary = train(cfg, resume=args.resume, log=lambda msg: print(msg, file=sys.stderr, flush=True))
    finally:
        cleanup_distributed()
    if summary.get("rank", 0) == 0:  # one line per run, not per torchrun process
        last = summary["last"]
        print(f"done: {summary['global_step']} optimiser steps, {summary['epochs']} epochs; "
              f"last O-ACC {last.get('o_acc', float('nan')):.3f}, best {summary['best_o_acc']:.3f} "
              f"(epoch {summary['best_epoch']}); run folder {summary['run_dir']}")
    return 0
