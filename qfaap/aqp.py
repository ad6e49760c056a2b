"""The Adversarial Quality Patch, as a notebook imports it: ``from qfaap.aqp import optimize_aqp, AQPConfig``.

The face of :mod:`qfaap.attack`: the patch and its files (:mod:`qfaap.attack.patch`), the objective
(:mod:`qfaap.attack.loss`), its settings (:mod:`qfaap.attack.config`) and the optimiser
(:mod:`qfaap.attack.optimize`).
"""

from .attack.config import AQPConfig
from .attack.loss import AQPLoss, aqp_loss, total_variation
from .attack.optimize import AQPResult, optimize_aqp
from .attack.patch import (Placement, apply_patch, check_patch, init_patch, load_patch, paste_in_mask, resize_patch,
                           sample_placements, save_patch)
from .errors import AttackError

__all__ = ["AQPConfig", "AQPLoss", "AQPResult", "AttackError", "Placement", "apply_patch", "aqp_loss", "check_patch",
           "init_patch", "load_patch", "optimize_aqp", "paste_in_mask", "resize_patch", "sample_placements",
           "save_patch", "total_variation"]
