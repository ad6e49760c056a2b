"""The paper's Tables I-VII for a model and an AQP, as a notebook imports it: ``from qfaap.evaluate import evaluate``.

The face of :mod:`qfaap.attack.evaluate`.
"""

from .attack.evaluate import EvalConfig, EvalResult, evaluate, write_eval

__all__ = ["EvalConfig", "EvalResult", "evaluate", "write_eval"]
