"""``qfaap quickstart``: the main job end to end, on the shipped model and AQP (or from scratch)."""

from __future__ import annotations

import argparse

from ..config import add_config_args, config_from_args


def register(subparsers, name: str, help_text: str) -> None:
    from ..quickstart import QuickstartConfig

    p = subparsers.add_parser(
        name, help=help_text,
        description="Render a fresh synthetic test set of novel objects, print the AQP / AQP&PQGD table with "
                    "the noise control, run a short ND-ACC and CH-Rate trial set on the simulated cobot, and "
                    "write tables, figures and report.md into one folder. Uses a model and its AQP shipped in "
                    "qfaap/shipped/assets/<name>/ (--model NAME, default the shipped default) unless --from-scratch "
                    "(render, train and optimise with small budgets first). "
                    "Re-running with the same --out resumes.",
        epilog="examples:\n  qfaap quickstart\n  qfaap quickstart --model ggcnn\n  qfaap quickstart --out runs/qs --trials 10 --pairs 10 --scenes 10\n"
               "  qfaap quickstart --from-scratch --out runs/qs-scratch",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_args(p, QuickstartConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..quickstart import QuickstartConfig, run_quickstart

    run_quickstart(config_from_args(QuickstartConfig, args), log=print)
    return 0
