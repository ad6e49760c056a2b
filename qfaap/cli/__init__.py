"""The ``qfaap`` command line: one module per subcommand under ``qfaap.cli``.

Each command module exposes ``register(subparsers)`` which adds its parser and
sets ``func`` to the function that runs it. Heavy imports (torch, pybullet)
happen inside those functions so ``qfaap --help`` stays instant.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import signal
import sys
import threading
from typing import Iterator, Sequence

from ..errors import QfaapError

# (command, module under qfaap.cli, one-line help)
COMMANDS: list[tuple[str, str, str]] = [
    ("train-model", "train_model", "train a grasp network of the zoo on a dataset"),
    ("optimize-aqp", "optimize_aqp", "optimise an Adversarial Quality Patch against a frozen model"),
    ("eval", "evaluate", "evaluate O-ACC / Q-ACC of a model with an AQP and PQGD"),
    ("sim-trials", "sim_trials", "run the ND-ACC and CH-Rate protocols on the simulated cobot"),
    ("trials-report", "trials_report", "tables, Wilson intervals and McNemar tests of sim-trials runs"),
    ("run-frames", "run_frames", "run the QFAAP policy on recorded frames (video or image folder)"),
    ("make-dataset", "make_dataset", "render a synthetic grasp dataset in the simulator"),
    ("prepare-cornell", "prepare_cornell", "write Cornell depth TIFFs from the point clouds"),
    ("import-weights", "import_weights", "convert a published GR-ConvNet / QFAAP / GG-CNN model into a qfaap checkpoint"),
    ("quickstart", "quickstart", "the main job: shipped model + AQP, evaluation and simulated trials"),
]


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = argparse.ArgumentParser(
        prog="qfaap",
        description="QFAAP: make learned planar grasping safe around human hands.",
    )
    parser.add_argument("--version", action="version", version=f"qfaap {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, help_text in COMMANDS:
        importlib.import_module(f"{__name__}.{module}").register(subparsers, name, help_text)
    return parser


class Terminated(BaseException):
    """SIGTERM arrived while a command ran: raised so that ``finally`` blocks stop workers (a BaseException,
    like KeyboardInterrupt, so that no ``except Exception`` turns it into a reported error)."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


@contextlib.contextmanager
def _sigterm_unwinds() -> Iterator[None]:
    """Turn SIGTERM into :class:`Terminated` while a command runs.

    Python's default SIGTERM ends the process without unwinding, so sim-trials'
    spawn workers were orphaned mid-trial. Only the default handler is replaced
    (a caller's own handler wins), and only in the main thread, where signals land.
    """
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        with _sigterm_unwinds():
            return int(args.func(args) or 0)
    except QfaapError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("terminated", file=sys.stderr)
        return 143


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
