"""Projected Quality Gradient Descent, as a notebook imports it: ``from qfaap.pqgd import pqgd``.

The face of :mod:`qfaap.attack.pqgd` (paper Eq. 11-13, SPEC §4).
"""

from .attack.pqgd import pqgd, quality_of

__all__ = ["pqgd", "quality_of"]
