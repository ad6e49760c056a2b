"""The models qfaap ships, one folder each under ``qfaap/shipped/assets/<name>/``.

    registry  the shipped models by name, the default, and the files a command uses when none is named
    cards     model cards: the commands that made a model and what they measured, checked against those commands

``from qfaap.shipped import shipped_model`` is the face (the names load on first use).
"""

from .._faces import lazy_face

_EXPORTS = dict.fromkeys(["ASSETS", "DEFAULT_MODEL", "ShippedModel", "resolve_model_files", "shipped_model",
                          "shipped_model_of", "shipped_names"], ".registry")
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_face(__name__, _EXPORTS)
