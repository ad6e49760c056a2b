"""Package faces that load on first use: ``from qfaap.policy import load_policy`` without importing torch for
``qfaap.policy.config`` (which ``qfaap --help`` reads)."""

from __future__ import annotations

from importlib import import_module
from typing import Any, Callable, Mapping


def lazy_face(package: str, exports: Mapping[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """Module ``__getattr__`` and ``__dir__`` (PEP 562) that hand on ``name`` from the submodule ``exports[name]``.

    ``exports`` maps each public name to a module relative to ``package`` (``".config"``); the submodule is
    imported when the name is first read, and the value is cached in the package's namespace.
    """
    namespace = import_module(package).__dict__

    def __getattr__(name: str) -> Any:
        try:
            module = exports[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(import_module(module, package), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted({*namespace, *exports})

    return __getattr__, __dir__
