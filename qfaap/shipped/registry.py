"""The models shipped with qfaap, one folder per model: ``qfaap/shipped/assets/<name>/``.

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
from typing import Any, Callable

from ..errors import ConfigError

ASSETS = Path(__file__).resolve().parent / "assets"
#: the model ``qfaap quickstart`` (and every command's "shipped" default) uses when none is named: GR-ConvNet,
#: whose 10 x 10 ND-ACC and CH-Rate tables are better for QFAAP than GG-CNN's (docs/sim-trials.md); GG-CNN
#: stays shipped as the fast alternative (``--model ggcnn``)
DEFAULT_MODEL = "grconvnet"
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
    """Names of the shipped models (the folders under ``qfaap/shipped/assets`` that hold a card), sorted."""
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


def shipped_model_of(checkpoint: str | Path) -> ShippedModel | None:
    """The shipped model whose checkpoint ``checkpoint`` is (the same file, or a byte-identical copy); else None."""
    path = Path(checkpoint)
    if not path.is_file():
        return None
    digest = None
    for name in shipped_names():
        try:
            m = shipped_model(name)
        except ConfigError:
            continue
        if path.resolve() == m.checkpoint.resolve():
            return m
        if path.stat().st_size == m.checkpoint.stat().st_size:
            from ..fileio import sha256_file

            digest = digest or sha256_file(path)
            if digest == sha256_file(m.checkpoint):
                return m
    return None


def resolve_model_files(checkpoint: str | Path | None, patch: str | Path | None, *, needs_patch: bool,
                        log: Callable[[str], None] | None = None) -> tuple[str, Any]:
    """``(checkpoint, patch)`` a command runs on, with the shipped defaults filled in and reported.

    No ``checkpoint``: the shipped default model's (:func:`shipped_model`); a shipped model's name (and
    no file of that name): that model's. No ``patch`` where
    ``needs_patch``: the shipped AQP of that model, but only when the checkpoint *is* a shipped model
    (:func:`shipped_model_of`). An AQP is optimised against one network, so a user's own checkpoint
    is never paired with another model's patch: ``patch`` then stays as given (empty), and the
    command reports that it needs ``--patch``. ``log`` receives one line per default taken.
    """
    say = log or (lambda s: None)
    shipped = None
    if checkpoint and not Path(checkpoint).exists() and str(checkpoint) in shipped_names():
        shipped = shipped_model(str(checkpoint))       # a shipped model by name (a file of that name wins)
        checkpoint = shipped.checkpoint
        say(f"checkpoint: the shipped model {shipped.name!r} ({checkpoint})")
    elif not checkpoint:
        try:
            shipped = shipped_model()
        except ConfigError as exc:
            raise ConfigError(f"no --checkpoint given and no shipped default: {exc}") from None
        checkpoint = shipped.checkpoint
        say(f"checkpoint: the shipped model {shipped.name!r} ({checkpoint}); --checkpoint picks another")
    if needs_patch and not patch:
        shipped = shipped or shipped_model_of(checkpoint)
        if shipped is not None:
            patch = str(shipped.patch)
            say(f"patch: the shipped AQP of {shipped.name!r} ({patch}); --patch picks another")
    return str(checkpoint), patch
