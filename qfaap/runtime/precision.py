"""Numeric precision of the network passes: ``fp32`` or ``bf16`` autocast, and ``auto`` to pick from the hardware.

One place decides and applies it; every command and the library call it::

    from qfaap.runtime.precision import network, resolve_precision

    p = resolve_precision("auto", device)        # "bf16" on a CPU with AMX / AVX-512-BF16 or a bf16 GPU
    maps = network(model, rgb, depth, precision=p)   # the model under autocast, the maps back in fp32

Only the network runs under autocast. Its maps come back as fp32, so losses,
the quality normalisation, Q-ACC and every argmax are computed in fp32; the
weights stay fp32 (bf16 has fp32's exponent range, so no loss scaling is
needed). ``auto`` picks bf16 on CUDA devices that support it and on CPUs with
native bf16 arithmetic (AMX or AVX-512-BF16, from torch's CPU capabilities or
``/proc/cpuinfo``), confirmed once per process by a short timing, because a
CPU that has the instructions can still run bf16 slower than fp32; fp32
everywhere else. The environment variable ``QFAAP_CPU_BF16=1`` / ``0``
overrides the CPU detection (and the timing) when it is wrong for a machine.

``auto`` is resolved once per device and process (:func:`resolve_precision`
caches its answer per device, ``"cpu"`` or ``"cuda:N"``, and the CPU's flags
are read once); :func:`clear_precision_cache` forgets every cached answer, so
the next ``auto`` detects (and times) again.

Nothing here imports torch at module level, so configs can name
:data:`PRECISIONS` without loading it.
"""

from __future__ import annotations

import contextlib
import functools
import os
from pathlib import Path
from typing import Any, ContextManager

from ..errors import ConfigError

#: what ``--precision`` accepts
PRECISIONS = ("auto", "fp32", "bf16")
#: what a resolved precision is
RESOLVED = ("fp32", "bf16")
#: help text shared by every command's ``precision`` field
PRECISION_HELP = ("auto (bf16 autocast on CPUs with AMX/AVX-512-BF16 and on bf16 GPUs, else fp32), fp32 or bf16; "
                  "only the network runs in bf16, losses and decisions stay fp32")
#: CPU flags (torch's capability names and /proc/cpuinfo's) that mean native bf16 arithmetic
CPU_BF16_FLAGS = ("amx_bf16", "avx512_bf16")
#: bf16 must beat fp32 by this factor in the start-up timing for ``auto`` to choose it on a CPU
CPU_SPEEDUP_NEEDED = 1.2


def check_precision(name: Any) -> str:
    """``name`` if it is one of :data:`PRECISIONS`; otherwise a one-line :class:`ConfigError`."""
    if name in PRECISIONS:
        return name
    hint = " (fp16 is not offered: bf16 has fp32's range and needs no loss scaling)" if name == "fp16" else ""
    raise ConfigError(f"unknown precision {name!r}; use {', '.join(PRECISIONS)}{hint}")


@functools.lru_cache(maxsize=None)   # read once per process (clear_precision_cache forgets it)
def _proc_cpuinfo_flags(path: str | Path = "/proc/cpuinfo") -> frozenset[str]:
    """The ``flags`` of the first processor in ``/proc/cpuinfo`` (empty where the file does not exist)."""
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return frozenset(value.split())
    return frozenset()


@functools.lru_cache(maxsize=None)   # detected once per process (clear_precision_cache forgets it)
def cpu_bf16_flags() -> frozenset[str]:
    """Which of :data:`CPU_BF16_FLAGS` this CPU reports, from torch's capabilities and ``/proc/cpuinfo``."""
    found: set[str] = set()
    try:
        import torch

        caps = torch.cpu.get_capabilities()
        found |= {f for f in CPU_BF16_FLAGS if caps.get(f)}
    except (AttributeError, RuntimeError):   # an older torch without get_capabilities
        pass
    return frozenset(found | (_proc_cpuinfo_flags() & set(CPU_BF16_FLAGS)))


def cpu_has_native_bf16() -> bool:
    """True when the CPU has bf16 arithmetic (AMX or AVX-512-BF16); ``QFAAP_CPU_BF16`` overrides."""
    override = os.environ.get("QFAAP_CPU_BF16", "").strip().lower()
    if override in ("1", "true", "yes"):
        return True
    if override in ("0", "false", "no"):
        return False
    return bool(cpu_bf16_flags())


@functools.lru_cache(maxsize=None)
def cpu_bf16_is_faster(threads: int) -> bool:
    """A short timing (about 0.1 s, once per process and thread count): is bf16 autocast faster than fp32 here?

    A small convolutional stack, forward and input-gradient as in a PQGD
    step, median of three calls after a warm-up. bf16 wins only when it is at
    least :data:`CPU_SPEEDUP_NEEDED` times faster, so timing noise does not
    switch a machine to a precision that gains nothing.
    """
    import time

    import torch
    from torch import nn

    gen = torch.Generator().manual_seed(0)
    net = nn.Sequential(nn.Conv2d(3, 32, 3, padding=1), nn.ReLU(), nn.Conv2d(32, 32, 3, padding=1), nn.ReLU(),
                        nn.Conv2d(32, 1, 3, padding=1)).to(memory_format=torch.channels_last)
    for p in net.parameters():
        p.requires_grad_(False)
    x0 = torch.rand(1, 3, 96, 96, generator=gen).contiguous(memory_format=torch.channels_last)

    def step(bf16: bool) -> float:
        x = x0.clone().requires_grad_(True)
        t0 = time.perf_counter()
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
        with torch.enable_grad():
            with ctx:
                y = net(x)
            torch.autograd.grad(y.float().mean(), x)
        return time.perf_counter() - t0

    times: dict[bool, list[float]] = {False: [], True: []}
    for bf16 in (False, True):
        step(bf16)   # warm-up: oneDNN builds its kernels on the first call
    for _ in range(3):
        for bf16 in (False, True):   # interleaved, so load drift hits both alike
            times[bf16].append(step(bf16))
    return bf16_wins(times[False], times[True])


def bf16_wins(fp32_seconds, bf16_seconds) -> bool:
    """The timing's verdict: the median bf16 call at least :data:`CPU_SPEEDUP_NEEDED` times faster."""
    import statistics

    return statistics.median(fp32_seconds) >= CPU_SPEEDUP_NEEDED * statistics.median(bf16_seconds)


def cuda_supports_bf16(device: Any) -> bool:
    """Native bf16 on this CUDA device (Ampere or newer); emulated bf16 does not count."""
    import torch

    dev = _device_of(device)
    return _cuda_bf16(dev.index if dev.index is not None else torch.cuda.current_device())


@functools.lru_cache(maxsize=None)
def _cuda_bf16(index: int) -> bool:
    import torch

    with torch.cuda.device(index):
        try:
            return bool(torch.cuda.is_bf16_supported(including_emulation=False))
        except TypeError:   # a torch without the keyword
            return bool(torch.cuda.is_bf16_supported())


def _device_of(device: Any):
    import torch

    if device is None:
        return torch.device("cpu")
    return device if isinstance(device, torch.device) else torch.device(device)


#: ``auto`` resolved, per device key (:func:`_device_key`): filled by :func:`resolve_precision`
_AUTO: dict[str, str] = {}


def _device_key(dev: Any) -> str:
    """The cache key of a device: ``"cpu"`` (any index), ``"cuda:N"`` (N: the current device when not given)."""
    if dev.type != "cuda":
        return dev.type
    if dev.index is None:
        import torch

        if not torch.cuda.is_available():
            return "cuda"
        return f"cuda:{torch.cuda.current_device()}"
    return f"cuda:{dev.index}"


def resolve_precision(name: str, device: Any = None) -> str:
    """The precision to run with on ``device``: ``"fp32"`` or ``"bf16"``.

    ``auto`` picks bf16 on a CUDA device that supports it and on a CPU with
    native bf16 that also measures faster with it, fp32 elsewhere; it is
    decided once per device and process (:func:`clear_precision_cache`
    forgets the answers). An explicit ``bf16`` is honoured on any CPU
    (emulated where the CPU lacks it: correct, but slower than fp32) and
    refused on a GPU without bf16; ``fp32`` and ``bf16`` never run the
    detection.
    """
    name = check_precision(name)
    dev = _device_of(device)
    if name == "fp32":
        return "fp32"
    if name == "bf16":
        return _explicit_bf16(dev)
    key = _device_key(dev)
    if key not in _AUTO:
        _AUTO[key] = _resolve_auto(dev)
    return _AUTO[key]


def _explicit_bf16(dev: Any) -> str:
    """``bf16`` where ``dev`` can run it; a one-line :class:`ConfigError` where it cannot."""
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"precision bf16 is offered on cpu and cuda devices, not on {dev.type!r}")
    if dev.type == "cuda" and not cuda_supports_bf16(dev):
        raise ConfigError(f"precision bf16 requested but {dev} does not support bf16; use fp32 or auto")
    return "bf16"


def _resolve_auto(dev: Any) -> str:
    """What ``auto`` means on ``dev``: the detection (and on a CPU the timing) that :func:`resolve_precision` caches."""
    if dev.type == "cuda":
        return "bf16" if cuda_supports_bf16(dev) else "fp32"
    if dev.type != "cpu" or not cpu_has_native_bf16():
        return "fp32"
    if os.environ.get("QFAAP_CPU_BF16", "").strip().lower() in ("1", "true", "yes"):
        return "bf16"   # forced: no timing
    import torch

    return "bf16" if cpu_bf16_is_faster(torch.get_num_threads()) else "fp32"


def clear_precision_cache() -> None:
    """Forget every cached answer: ``auto`` per device, the CPU's flags, the bf16 timing, the CUDA bf16 support.

    The next ``resolve_precision("auto", ...)`` detects (and times) again, e.g. in a test that changes
    the detection or after ``QFAAP_CPU_BF16`` changed.
    """
    _AUTO.clear()
    for cached in _CACHED:
        cached.cache_clear()


#: the cached detections, as defined here (a test may monkeypatch the module's names)
_CACHED = (_proc_cpuinfo_flags, cpu_bf16_flags, cpu_bf16_is_faster, _cuda_bf16)
resolve_precision.cache_clear = clear_precision_cache   # type: ignore[attr-defined]  # as functools' caches


def describe(precision: str) -> str:
    """How a resolved precision is printed: ``fp32`` or ``bf16 autocast``."""
    return "bf16 autocast" if precision == "bf16" else "fp32"


def autocast(precision: str, device: Any = None) -> ContextManager:
    """The autocast context of ``precision`` on ``device`` (a no-op for fp32); ``auto`` is resolved first."""
    p = precision if precision in RESOLVED else resolve_precision(precision, device)
    if p == "fp32":
        return contextlib.nullcontext()
    import torch

    return torch.autocast(device_type=_device_of(device).type, dtype=torch.bfloat16)


def as_fp32(maps: Any) -> Any:
    """Each map of a model output (a ``GraspMaps`` or any tuple of tensors) as fp32, differentiably."""
    cast = [m.float() for m in maps]
    return type(maps)(*cast) if hasattr(maps, "_fields") else type(maps)(cast)


def network(model: Any, rgb: Any = None, depth: Any = None, *, precision: str = "fp32", device: Any = None) -> Any:
    """``model(rgb, depth)`` under the autocast of ``precision``, with its maps returned in fp32.

    ``device`` defaults to the device of ``rgb`` (or ``depth``). Gradients
    flow through the casts, so PQGD and the AQP step differentiate it as
    they would the fp32 model.
    """
    if device is None:
        ref = rgb if rgb is not None else depth
        device = ref.device if ref is not None else None
    if precision == "fp32":
        return model(rgb, depth)
    with autocast(precision, device):
        maps = model(rgb, depth)
    return as_fp32(maps)


__all__ = ["PRECISIONS", "PRECISION_HELP", "RESOLVED", "as_fp32", "autocast", "bf16_wins", "check_precision",
           "clear_precision_cache", "cpu_bf16_flags", "cpu_bf16_is_faster", "cpu_has_native_bf16", "describe",
           "network", "resolve_precision"]
