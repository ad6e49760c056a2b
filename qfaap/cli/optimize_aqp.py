"""``qfaap optimize-aqp``: optimise an Adversarial Quality Patch against a frozen model (SPEC §3, §13).

Adam (AMSGrad) at lr 0.03, ×0.1 at epochs 30 and 40, 50 epochs of batch 8,
the patch pasted at a random scale (0.1–1 of its side) and position per
sample, the paper's loss (or the reference code's). After every epoch the
patch is scored on the held-out split (no augmentation, a fixed seeded table
of placements) for AQP and AQP&PQGD Q-ACC, written as a lossless 8-bit PNG
and as a tensor, and the best one is kept. ``--resume`` continues from the
last finished epoch; under ``torchrun`` each process takes its share of the
batches and the patch gradients are averaged. The network runs at
``--precision`` (``auto``: bf16 autocast where the hardware has it); the loss,
the patch and its optimiser are fp32. Without ``--checkpoint`` the shipped
default model is attacked.

Run folder: ``config.yaml``, ``metrics.csv``, ``patches/epoch_NNN.{png,pt}``,
``aqp_best.{png,pt}``, ``aqp_last.{png,pt}``, ``state.pt`` (resume),
``qacc_per_epoch.png`` (Fig. 4).

The loop is :func:`qfaap.aqp.optimize_aqp`; this module parses the flags and prints.
"""

from __future__ import annotations

import argparse

# AQPConfig, BEST_METRICS, LOWER_IS_BETTER and load_aqp_config lived here before the loop moved into
# the library; they stay importable from here
from ..attack.config import BEST_METRICS, LOWER_IS_BETTER, AQPConfig, load_aqp_config
from ..config import add_config_args, config_from_args


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.split("\n\n")[0],
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_config_args(p, AQPConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return optimize(config_from_args(AQPConfig, args))


def optimize(cfg: AQPConfig) -> int:
    """Run the optimisation described by ``cfg``, printing its progress; returns 0 (the command's exit code)."""
    from ..attack.optimize import optimize_aqp

    optimize_aqp(cfg, save=True, progress=lambda line: print(line, flush=True))
    return 0


__all__ = ["AQPConfig", "BEST_METRICS", "LOWER_IS_BETTER", "optimize", "load_aqp_config", "register"]
