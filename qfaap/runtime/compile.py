"""``--compile``: ``torch.compile`` of the network's forward, opt-in.

One function applies it for every command and the library::

    from qfaap.runtime.compile import compile_network

    model = compile_network(model, cfg.compile)   # the model itself when False

Only the network is compiled. The steps around it stay eager: PQGD's sign
step, the AQP's Adam step and the training optimiser. The compiled module
(torch's ``OptimizedModule``) shares the model's parameters and forwards
attribute access to it, so ``modality``, ``input_size``, ``model_name``,
``preprocess`` and ``check_size`` read as before, and
:func:`qfaap.models.checkpoint.unwrap_model` finds the model inside, so a
checkpoint keeps the plain weights (keys without ``_orig_mod.``).

Compilation is lazy: it happens on the first call, once per input shape and
grad mode (an inference pass and a PQGD step are two graphs), and costs tens
of seconds on a small CPU. It pays on long runs on one machine
(``docs/precision.md``).

Nothing here imports torch at module level, so configs can name
:data:`COMPILE_HELP` without loading it.
"""

from __future__ import annotations

from typing import Any, TypeVar

from ..errors import ConfigError

M = TypeVar("M")

#: help text shared by every command's ``compile`` field
COMPILE_HELP = ("torch.compile the network (opt-in; the gradient and optimiser steps stay eager): tens of seconds "
                "of compilation up front, which pays on long runs, not on a quickstart (default: off)")


def is_compiled(model: Any) -> bool:
    """Whether ``model`` is already a ``torch.compile`` wrapper (an ``OptimizedModule``)."""
    return "_orig_mod" in getattr(model, "_modules", {})


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return (text.splitlines()[0][:200] if text else "") or type(exc).__name__


def _device_type(model: Any) -> str:
    try:
        return next(model.parameters()).device.type
    except (AttributeError, StopIteration):
        return "cpu"


def _check_backend(device_type: str) -> None:
    """A one-line :class:`ConfigError` where the default backend (inductor) cannot build code for ``device_type``.

    torch.compile is lazy, so without this a missing C++ compiler (CPU) or Triton (CUDA) would surface as a
    long traceback on the first network pass instead of before the run starts.
    """
    import torch

    if not hasattr(torch, "compile"):
        raise ConfigError(f"--compile needs torch >= 2.0 (this is torch {torch.__version__}); run without --compile")
    import torch._dynamo

    supported = getattr(torch._dynamo, "is_dynamo_supported", lambda: True)
    if not supported():
        raise ConfigError(f"--compile: torch {torch.__version__} cannot compile on this Python; run without "
                          "--compile")
    if device_type == "cpu":
        try:
            from torch._inductor.cpp_builder import get_cpp_compiler
        except ImportError:   # another torch: its compiler search lives elsewhere, the first pass will tell
            return
        try:
            get_cpp_compiler()
        except Exception as exc:  # noqa: BLE001 - torch raises its own error kinds for a missing compiler
            raise ConfigError(f"--compile needs a C++ compiler on CPU (torch.compile builds C++ kernels): "
                              f"{_first_line(exc)}; install g++ or run without --compile") from None
    elif device_type == "cuda":
        try:
            from torch.utils._triton import has_triton
        except ImportError:
            return
        if not has_triton():
            raise ConfigError("--compile needs Triton on CUDA (pip install triton); run without --compile")


def compile_network(model: M, enabled: bool) -> M:
    """``torch.compile(model)`` when ``enabled``, else ``model`` itself (also when it is compiled already).

    Call it after the model is on its device and in its memory format; a machine where torch.compile cannot
    work is a one-line :class:`ConfigError`.
    """
    if not enabled or is_compiled(model):
        return model
    _check_backend(_device_type(model))
    import torch

    try:
        return torch.compile(model)
    except Exception as exc:  # noqa: BLE001 - whatever torch.compile refuses, the message is one line
        raise ConfigError(f"--compile: torch.compile could not set up ({_first_line(exc)}); run without "
                          "--compile") from None


__all__ = ["COMPILE_HELP", "compile_network", "is_compiled"]
