"""``qfaap eval``: O-ACC, Q-ACC, Q-ACC-raw and speed of a model with an AQP and PQGD (paper Tables I–VII).

The held-out split is scored without augmentation, with the patch placed
from a fixed seeded table (squares of random scale and position, or hand
silhouettes touching the object with ``--mask-shape hand``). Rows: the clean
image (its quality inside the same masks), a uniform-noise patch of the same
size and placement with and without PQGD (the control of SPEC §13), the AQP,
and AQP&PQGD for every N of ``--pqgd-iters``. O-ACC is the model's rectangle
accuracy on the clean images, repeated on each row as in the paper's tables.
Speeds are seconds per image (paste + PQGD + prediction), warm-up excluded,
at ``--precision`` (``auto``: bf16 autocast where the hardware has it; the
header line names the one that ran; Q-ACC and O-ACC are computed in fp32).
Beyond the paper, ``Ring max Q`` is the mean over images of the highest raw
quality in a ``--ring-px`` band around the mask: what an object touching the
patch keeps (lower than the ``original`` row = suppressed). Without
``--checkpoint`` the shipped default model is scored, with its shipped AQP
unless ``--patch`` names another.

Run folder: ``results.csv`` / ``results.md`` (the table), ``table7.csv`` /
``table7.md`` and ``heatmap_iters.png`` (Q-ACC by N; with ``--sweep-epochs``
and a run folder as ``--patch``, by N and epoch as Fig. 8),
``overlays.png`` (Fig. 5–7) and ``config.yaml``.

The scoring is :func:`qfaap.evaluate.evaluate`; this module parses the flags, writes and prints.
"""

from __future__ import annotations

import argparse
from typing import Callable

from ..config import add_config_args, config_from_args
# EvalConfig, resolve_patch_path and markdown_table lived here before the evaluation moved into the
# library; they stay importable from here
from ..attack.evaluate import EvalConfig, markdown_table, resolve_patch_path


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.split("\n\n")[0],
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_config_args(p, EvalConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``qfaap eval``: the flags as an :class:`EvalConfig`, scored, written and printed; returns the exit code."""
    return score_and_write(config_from_args(EvalConfig, args))


def score_and_write(cfg: EvalConfig, log: Callable[[str], None] = print) -> int:
    """Score ``cfg``, write its run folder and print the tables; returns 0 (the command's exit code)."""
    from ..attack.evaluate import evaluate as evaluate_patch

    result = evaluate_patch(cfg, log=log)
    run_dir = result.write()
    log(result.text())
    log(f"\nresults in {run_dir}")
    return 0


__all__ = ["EvalConfig", "markdown_table", "register", "resolve_patch_path", "run", "score_and_write"]
