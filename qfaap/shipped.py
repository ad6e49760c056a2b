"""The models shipped with qfaap, one folder per model: ``qfaap/assets/<name>/``.

Each folder holds ``model.pt`` (a weights-only qfaap checkpoint), ``aqp.png``
(its Adversarial Quality Patch), ``card.json`` (the commands that made them and
what those commands measured, written by ``scripts/ship_model.py``) and
``README.md`` (the same card for people). Commands that need a model when the
user names none take :func:`shipped_model` ``()``::

    from qfaap.shipped import shipped_model
    m = shipped_model()            # the default; shipped_model("ggcnn") for a named one
    m.checkpoint, m.patch, m.card  # Path, Path, dict
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError

ASSETS = Path(__file__).resolve().parent / "assets"
#: the model ``qfaap quickstart`` (and every command's "shipped" default) uses when none is named
DEFAULT_MODEL = "ggcnn"
CHECKPOINT_FILE = "model.pt"
PATCH_FILE = "aqp.png"
CARD_FILE = "card.json"
README_FILE = "README.md"


@dataclass(frozen=True)
class ShippedModel:
    """One shipped model: its name, checkpoint, AQP and card (the parsed ``card.json``)."""

    name: str
    checkpoint: Path
    patch: Path
    card: dict[str, Any] = field(compare=False, hash=False, repr=False)

    @property
    def folder(self) -> Path:
        return self.checkpoint.parent

    @property
    def readme(self) -> Path:
        return self.folder / README_FILE


def shipped_names() -> list[str]:
    """Names of the shipped models (the folders under ``qfaap/assets`` that hold a card), sorted."""
    if not ASSETS.is_dir():
        return []
    return sorted(p.name for p in ASSETS.iterdir() if (p / CARD_FILE).is_file())


def _listing() -> str:
    names = shipped_names()
    return f"shipped: {', '.join(names)} (default {DEFAULT_MODEL})" if names else f"none is shipped in {ASSETS}"


def shipped_model(name: str | None = None) -> ShippedModel:
    """The shipped model ``name`` (``None``: :data:`DEFAULT_MODEL`); a one-line ConfigError otherwise."""
    name = DEFAULT_MODEL if name is None else name
    folder = ASSETS / name
    # a name is a folder name, never a path: "../x" or "a/b" must not reach outside the assets
    if not name or Path(name).name != name or not (folder / CARD_FILE).is_file():
        raise ConfigError(f"unknown shipped model {name!r}; {_listing()}")
    for file in (CHECKPOINT_FILE, PATCH_FILE):
        if not (folder / file).is_file():
            raise ConfigError(f"shipped model {name!r} is incomplete: {folder / file} is missing")
    try:
        card = json.loads((folder / CARD_FILE).read_text())
    except ValueError as exc:
        raise ConfigError(f"{folder / CARD_FILE} is not valid JSON ({exc})") from None
    return ShippedModel(name=name, checkpoint=folder / CHECKPOINT_FILE, patch=folder / PATCH_FILE, card=card)
