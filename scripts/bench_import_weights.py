#!/usr/bin/env python3
"""Time ``qfaap.models.torchfile.read_torch_file`` on a published model file, against an old copy of the module.

The median of ``--repeats`` reads, after one untimed read each. With ``--old PATH`` (an earlier
``torchfile.py``, e.g. ``git show HEAD~1:qfaap/models/torchfile.py > /tmp/torchfile_old.py``) the two readers
are timed interleaved, one read of each per round, so load drift on a shared host hits both alike, and the
ratio new / old is printed. Both must give the same tensors; the script says so or stops. ``--convert`` times
the whole of ``import_weights`` (read, convert, build the network, save the checkpoint) with each reader.

    python scripts/bench_import_weights.py --old /tmp/torchfile_old.py
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any, Callable

REPO = Path(__file__).resolve().parents[1]
DEFAULT_FILE = REPO.parent / "shared" / "data" / "real-samples" / "upstream-grconvnet" / "epoch_30_iou_0.97"


def load_old(path: Path) -> ModuleType:
    """An old ``torchfile.py`` as ``qfaap.models._old_torchfile``, inside the package so its relative imports
    (``..errors``, ``.safe_pickle``) resolve; registered before it runs, as dataclasses need."""
    import qfaap.models  # noqa: F401  (the package the old copy sits in)

    spec = importlib.util.spec_from_file_location("qfaap.models._old_torchfile", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _tensors(obj: Any) -> list:
    """Every tensor of a read object in visiting order (for the equality check)."""
    import torch

    if isinstance(obj, torch.Tensor):
        return [obj]
    if isinstance(obj, dict):
        return [t for v in obj.values() for t in _tensors(v)]
    if isinstance(obj, (list, tuple)):
        return [t for v in obj for t in _tensors(v)]
    if hasattr(obj, "__dict__") and not isinstance(obj, type):
        return _tensors(vars(obj))
    return []


def _same(a: Any, b: Any) -> bool:
    import torch

    ta, tb = _tensors(a), _tensors(b)
    return len(ta) == len(tb) and all(x.dtype == y.dtype and torch.equal(x, y) for x, y in zip(ta, tb))


def _converter(module: ModuleType, name: str) -> Callable[[Path], Any]:
    """The whole of ``import_weights`` (read, convert, build, save) with ``module``'s reader and stand-ins."""
    import tempfile

    from qfaap.models import upstream

    out = Path(tempfile.mkdtemp()) / f"{name}.pt"
    names = ("read_torch_file", "StandIn", "module_state_dict")

    def convert(path: Path) -> Any:
        saved = {n: getattr(upstream, n) for n in names}
        for n in names:
            setattr(upstream, n, getattr(module, n))
        try:
            return upstream.import_weights(path, out)[1].state_dict
        finally:
            for n, value in saved.items():
                setattr(upstream, n, value)
    return convert


def _timed(read: Callable[[Path], Any], path: Path) -> float:
    start = time.perf_counter()
    read(path)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("file", nargs="?", type=Path, default=DEFAULT_FILE, help=f"the model file (default {DEFAULT_FILE})")
    p.add_argument("--old", type=Path, default=None, help="an old torchfile.py to time against")
    p.add_argument("--repeats", type=int, default=15, help="timed reads of each reader (default 15)")
    p.add_argument("--convert", action="store_true",
                   help="time the whole of import_weights (read, convert, build the network, save) instead")
    p.add_argument("--threads", type=int, default=1,
                   help="torch intra-op threads (default 1: the old reader's copies otherwise wait on a busy "
                        "2-core host's thread pool, and the figures swing tenfold)")
    args = p.parse_args(argv)
    if not args.file.is_file():
        p.error(f"model file not found: {args.file}")
    import torch

    torch.set_num_threads(args.threads)

    from qfaap.models import torchfile

    modules = {"current": torchfile}
    if args.old is not None:
        modules["old"] = load_old(args.old)
    readers = {name: _converter(m, name) if args.convert else m.read_torch_file for name, m in modules.items()}
    first = {name: read(args.file) for name, read in readers.items()}   # untimed: warms caches and imports
    if "old" in first and not _same(first["current"], first["old"]):
        print("the two readers give different tensors", file=sys.stderr)
        return 1
    times: dict[str, list[float]] = {name: [] for name in readers}
    for _ in range(args.repeats):
        for name, read in readers.items():
            times[name].append(_timed(read, args.file))
    size = args.file.stat().st_size / 2**20
    print(f"{args.file.name} ({size:.2f} MiB), median of {args.repeats} reads each:")
    medians = {name: statistics.median(t) for name, t in times.items()}
    for name, m in medians.items():
        print(f"  {name:8s} {m * 1e3:8.2f} ms  (min {min(times[name]) * 1e3:.2f} ms)")
    if "old" in medians:
        print(f"  current / old = {medians['current'] / medians['old']:.2f} (the same tensors from both)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
