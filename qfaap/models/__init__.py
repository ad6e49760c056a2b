"""The grasp-model zoo: ``create_model(name, in_channels=3, **kw)`` and ``list_models()``.

Every model is a :class:`~qfaap.models.base.GraspModel`: RGB in [0, 1] and/or
depth in metres in, :class:`~qfaap.models.base.GraspMaps` (four raw maps at
the input size) out, preprocessing inside the model.
"""

from . import fcgnet, ggcnn, ggcnn2, grconvnet, se_resunet, tf_grasp  # noqa: F401  (register their models)
from ._registry import create_model, is_model, list_models, register_model
from .base import GraspMaps, GraspModel, compute_loss, frozen
from .checkpoint import load_checkpoint, save_checkpoint

__all__ = [
    "GraspMaps", "GraspModel", "compute_loss", "create_model", "frozen", "is_model",
    "list_models", "load_checkpoint", "register_model", "save_checkpoint",
]
