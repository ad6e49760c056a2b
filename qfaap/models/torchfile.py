"""Reading published torch files without running them: whole pickled models and state dicts, old and new formats.

``torch.load`` of a pickled whole model imports the author's classes and may
run any code the file names. :func:`read_torch_file` instead unpickles with an
allowlist (:mod:`qfaap.models.safe_pickle`): tensors are rebuilt by this module
from their raw storages, the layer and model classes of the known upstream
projects become inert :class:`StandIn` objects that only hold their pickled
attributes, and any other global (``os.system``, ``builtins.eval``, an unknown
class) stops the read with a one-line :class:`~qfaap.errors.CheckpointError`
naming it. Both of torch's file layouts are read: the zip archive (torch >= 1.6)
and the legacy stream (three header pickles, the pickle, the list of storages,
then every storage's bytes), in which the GR-ConvNet and GG-CNN authors
published their models.

What a file may claim is bounded by what it holds (docs/security.md): a storage
no more bytes than the file, a tensor no element outside its storage and no more
elements than it holds, an archive member no more bytes than the archive. The
object the pickle builds is walked once per shared object, at most
:data:`MAX_DEPTH` containers deep and :data:`MAX_ELEMENTS` entries in all; an
object that holds itself is refused.
"""

from __future__ import annotations

import math
import re
import struct
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable

import torch

from ..errors import CheckpointError
from .safe_pickle import (TORCH_LAYERS, UPSTREAM_CLASSES, Refused, SafeUnpickler, StandIn, StorageRef, TensorRef,
                          describe)

__all__ = ["LEGACY_MAGIC", "LEGACY_PROTOCOL", "MAX_DEPTH", "MAX_ELEMENTS", "MAX_MODULES", "TORCH_LAYERS",
           "UPSTREAM_CLASSES", "StandIn", "module_state_dict", "read_torch_file"]

LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
LEGACY_PROTOCOL = 1001
#: the deepest nesting of containers (dicts, lists, tuples, stand-ins) read; GR-ConvNet's file nests 8 deep
MAX_DEPTH = 100
#: the most container entries read, each shared container counted once
MAX_ELEMENTS = 2_000_000
#: the most module visits :func:`module_state_dict` makes (a shared submodule counts at every place it sits)
MAX_MODULES = 100_000
_HEADER_LIMIT = 1 << 16       # the legacy header's three pickles are a few dozen bytes each
_KEY = re.compile(r"[A-Za-z0-9_]{1,64}")
_NOT_TORCH = "not a torch file (neither a zip archive nor torch's legacy stream)"
_ATOMS = frozenset({str, int, float, bool, type(None), bytes, bytearray, complex, torch.dtype})


# --------------------------------------------------------------------------- storages


def _storage_key(key: Any) -> str:
    if type(key) is not str or not _KEY.fullmatch(key):
        raise CheckpointError(f"a storage is named {describe(key)} (refused: a storage key is a short name of "
                              "letters and digits, never a path)")
    return key


def _storage_dtype(dtype: Any, key: str) -> torch.dtype:
    if not isinstance(dtype, torch.dtype):
        raise CheckpointError(f"storage {key} is of {describe(dtype)}, not a storage type")
    return dtype


def _claimed_numel(numel: Any, dtype: torch.dtype, key: str, limit: int) -> int:
    """A storage's declared element count, refused when its bytes would exceed the file's ``limit``."""
    if type(numel) is not int or numel < 0:
        raise CheckpointError(f"storage {key} declares {describe(numel)} elements")
    if numel * dtype.itemsize > limit:
        raise CheckpointError(f"storage {key} claims {numel * dtype.itemsize} bytes, more than the whole file "
                              f"holds ({limit}): truncated, or refused")
    return numel


def _storage_tensor(raw: bytes | memoryview, ref: StorageRef) -> torch.Tensor:
    """The storage's elements (1-D) from its raw bytes, of which it needs the first ``ref.numel`` elements."""
    nbytes = ref.numel * ref.dtype.itemsize
    if len(raw) < nbytes:
        raise CheckpointError(f"storage {ref.key} holds {len(raw)} bytes, {nbytes} expected (truncated?)")
    if not nbytes:
        return torch.empty(0, dtype=ref.dtype)
    buf = bytearray(raw[:nbytes])
    if ref.dtype is torch.bool:   # a byte other than 0 and 1 is no bool
        return torch.frombuffer(buf, dtype=torch.uint8) != 0
    return torch.frombuffer(buf, dtype=ref.dtype)


def _tensor(ref: TensorRef) -> torch.Tensor:
    """The tensor a record describes, as a view of its storage, refused when it reaches outside it."""
    st = ref.storage
    if st.data is None:
        raise CheckpointError(f"storage {st.key} has no bytes in the file (truncated?)")
    numel = math.prod(ref.size)
    if not numel:
        return torch.empty(ref.size, dtype=st.dtype)
    last = ref.offset + sum((n - 1) * s for n, s in zip(ref.size, ref.stride))
    if last >= st.numel:
        raise CheckpointError(f"a tensor of size {list(ref.size)[:8]} does not fit its storage {st.key} "
                              f"({st.numel} elements; refused)")
    if numel > st.numel:
        raise CheckpointError(f"a tensor of {numel} elements repeats the {st.numel} of its storage {st.key} "
                              "(refused: a tensor claims no more elements than its storage holds)")
    return torch.as_strided(st.data, ref.size, ref.stride, st.offset + ref.offset)


# --------------------------------------------------------------------------- the zip layout


def _outside(name: str) -> bool:
    """Whether an archive member's name would point out of the archive's folder if it were extracted."""
    parts = re.split(r"[/\\]", name)
    return name.startswith(("/", "\\")) or ".." in parts or ":" in parts[0]


def _member(zf: zipfile.ZipFile, name: str, limit: int) -> bytes:
    info = zf.getinfo(name)
    if info.file_size > limit:
        raise CheckpointError(f"archive member {name[:80]!r} claims {info.file_size} bytes, more than the "
                              f"archive's {limit} (refused)")
    return zf.read(info)


def _zip_storage_ref(refs: dict[str, StorageRef], limit: int) -> Callable[[tuple], StorageRef]:
    def storage_ref(pid: tuple) -> StorageRef:
        if len(pid) != 5:
            raise CheckpointError(f"a storage record has {len(pid)} fields, not 5")
        key = _storage_key(pid[2])
        dtype = _storage_dtype(pid[1], key)
        numel = _claimed_numel(pid[4], dtype, key, limit)
        ref = refs.setdefault(key, StorageRef(key, dtype, numel))
        if ref.dtype != dtype or ref.numel != numel:
            raise CheckpointError(f"storage {key} is declared twice, as different storages")
        return ref
    return storage_ref


def _read_archive(zf: zipfile.ZipFile, limit: int) -> Any:
    names = zf.namelist()
    bad = next((n for n in names if _outside(n)), None)
    if bad is not None:
        raise CheckpointError(f"the archive holds a member named {bad[:80]!r} (refused: a path outside the "
                              "archive)")
    members = set(names)
    pickles = [n for n in names if n.endswith("/data.pkl") or n == "data.pkl"]
    if not pickles:
        raise CheckpointError("a zip archive without data.pkl: not a torch file")
    prefix = pickles[0][: -len("data.pkl")]
    refs: dict[str, StorageRef] = {}
    obj = SafeUnpickler(_member(zf, pickles[0], limit), "the pickle data.pkl",
                        _zip_storage_ref(refs, limit)).load_checked()
    for key, ref in refs.items():
        name = f"{prefix}data/{key}"
        if name not in members:
            raise CheckpointError(f"the bytes of storage {key} are missing (truncated?)")
        ref.data = _storage_tensor(_member(zf, name, limit), ref)
    return obj


def _read_zip(path: Path) -> Any:
    limit = path.stat().st_size
    try:
        with zipfile.ZipFile(path) as zf:
            return _read_archive(zf, limit)
    except CheckpointError:
        raise
    except Exception as exc:   # zipfile raises BadZipFile, struct errors, UnicodeDecodeError, ... on damage
        text = (str(exc).strip().splitlines() or [""])[0][:120]
        raise CheckpointError(f"not a readable zip archive ({type(exc).__name__}: {text})") from None


# --------------------------------------------------------------------------- the legacy layout


def _legacy_storage_ref(roots: dict[str, StorageRef], views: list[StorageRef],
                        limit: int) -> Callable[[tuple], StorageRef]:
    def storage_ref(pid: tuple) -> StorageRef:
        if len(pid) not in (5, 6):
            raise CheckpointError(f"a storage record has {len(pid)} fields, not 5 or 6")
        key = _storage_key(pid[2])
        dtype = _storage_dtype(pid[1], key)
        root = roots.setdefault(key, StorageRef(key, dtype, _claimed_numel(pid[4], dtype, key, limit)))
        if root.dtype != dtype:
            raise CheckpointError(f"storage {key} is declared twice, as different storages")
        view = pid[5] if len(pid) == 6 else None
        if view is None:
            return root
        if type(view) is not tuple or len(view) != 3:
            raise CheckpointError(f"storage {key} has a view record of {describe(view)}")
        offset = _claimed_numel(view[1], dtype, key, limit)
        ref = StorageRef(key, dtype, _claimed_numel(view[2], dtype, key, limit), offset=offset)
        views.append(ref)
        return ref
    return storage_ref


def _legacy_pickle(data: bytes, pos: int, what: str, storage_ref: Callable[[tuple], StorageRef] | None = None,
                   limit: int | None = None) -> tuple[Any, int]:
    """The pickle at ``pos`` and the position after it."""
    kwargs = {} if limit is None else {"limit": limit}
    unpickler = SafeUnpickler(data, what, storage_ref, start=pos, **kwargs)
    obj = unpickler.load_checked()
    return obj, pos + unpickler.consumed


def _legacy_header(data: bytes) -> int:
    """Check the magic number, the protocol and the type sizes; the position after them."""
    pos = 0
    values = []
    for what in ("magic number", "protocol version", "type sizes"):
        try:
            value, pos = _legacy_pickle(data, pos, f"the legacy header's {what}", limit=_HEADER_LIMIT)
        except Refused:   # a hostile header says what it tried, not merely "not a torch file"
            raise
        except CheckpointError:   # any other failure here: the file is something else than torch's stream
            raise CheckpointError(_NOT_TORCH) from None
        values.append(value)
    magic, protocol, _sizes = values
    if type(magic) is not int or magic != LEGACY_MAGIC or type(protocol) is not int or protocol != LEGACY_PROTOCOL:
        raise CheckpointError(_NOT_TORCH)
    return pos


def _read_legacy_storages(view: memoryview, pos: int, keys: Any, roots: dict[str, StorageRef]) -> None:
    """Each listed storage's bytes: an int64 element count, then the elements."""
    if type(keys) is not list or any(type(k) is not str for k in keys) or len(set(keys)) != len(keys):
        raise CheckpointError(f"the list of storages is {describe(keys)}, not a list of distinct names")
    for key in keys:
        ref = roots.get(key)
        if ref is None:
            raise CheckpointError(f"storage {key[:64]!r} is listed but never used")
        if pos + 8 > len(view):
            raise CheckpointError(f"the file ends before the bytes of storage {key} (truncated)")
        (numel,) = struct.unpack_from("<q", view, pos)
        nbytes = numel * ref.dtype.itemsize
        if numel < 0 or pos + 8 + nbytes > len(view):
            raise CheckpointError(f"the file ends before the bytes of storage {key} (truncated)")
        ref.numel = numel
        ref.data = _storage_tensor(view[pos + 8:pos + 8 + nbytes], ref)
        pos += 8 + nbytes


def _read_legacy(data: bytes) -> Any:
    pos = _legacy_header(data)
    roots: dict[str, StorageRef] = {}
    views: list[StorageRef] = []
    obj, pos = _legacy_pickle(data, pos, "the pickle", _legacy_storage_ref(roots, views, len(data)))
    keys, pos = _legacy_pickle(data, pos, "the list of storages")
    _read_legacy_storages(memoryview(data), pos, keys, roots)
    for ref in views:
        root = roots[ref.key]
        if root.data is not None:
            if ref.offset + ref.numel > root.numel:
                raise CheckpointError(f"a view of storage {ref.key} runs past its {root.numel} elements")
            ref.data = root.data
    return obj


# --------------------------------------------------------------------------- the object


class _Rebuilder:
    """Turns every tensor record into its tensor through containers and stand-ins, each shared object once."""

    def __init__(self) -> None:
        self.done: dict[int, Any] = {}
        self.open: set[int] = set()
        self.elements = 0

    def __call__(self, obj: Any, depth: int = 0) -> Any:
        if type(obj) in _ATOMS:
            return obj
        key = id(obj)   # every object stays alive in the pickled tree, so its id is its name for the walk
        if key in self.done:
            return self.done[key]
        if key in self.open:
            raise CheckpointError(f"{describe(obj)} holds itself (refused: a self-containing structure)")
        if depth >= MAX_DEPTH:
            raise CheckpointError(f"containers nest deeper than {MAX_DEPTH} levels (refused)")
        self.open.add(key)
        out = self._rebuild(obj, depth + 1)
        self.open.discard(key)
        self.done[key] = out
        return out

    def _count(self, n: int) -> None:
        self.elements += n
        if self.elements > MAX_ELEMENTS:
            raise CheckpointError(f"the pickle holds more than {MAX_ELEMENTS} container entries (refused)")

    def _rebuild(self, obj: Any, depth: int) -> Any:
        kind = type(obj)
        if kind is TensorRef:
            return _tensor(obj)
        if kind is StorageRef:
            return _tensor(TensorRef(obj, 0, (obj.numel,), (1,)))
        # atoms are tested here, not in a call each: most entries of a pickled model are numbers and names
        atoms = _ATOMS
        if isinstance(obj, StandIn):
            attrs = obj.__dict__
            self._count(len(attrs))
            for name, value in list(attrs.items()):
                if type(value) not in atoms:
                    attrs[name] = self(value, depth)
            return obj
        if isinstance(obj, dict):   # keys are numbers or strings (checked as they were unpickled)
            self._count(len(obj))
            out = OrderedDict() if isinstance(obj, OrderedDict) else {}
            for name, value in obj.items():
                out[name] = value if type(value) in atoms else self(value, depth)
            return out
        if kind is list or kind is tuple:
            self._count(len(obj))
            return kind([v if type(v) in atoms else self(v, depth) for v in obj])
        return obj   # sets (of numbers and strings), stand-in classes, the allowlisted functions


def read_torch_file(path: str | Path) -> Any:
    """The object a torch file holds, read without running anything from it (see the module docstring).

    Returns plain containers, tensors (views of their storages, as ``torch.load`` gives them) and
    :class:`StandIn` objects for pickled modules; anything else is a one-line :class:`CheckpointError`.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"weights file not found: {path}")
    try:
        obj = _read_zip(path) if zipfile.is_zipfile(path) else _read_legacy(path.read_bytes())
        return _Rebuilder()(obj)
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    except OSError as exc:
        raise CheckpointError(f"cannot read {path} ({exc.strerror or type(exc).__name__})") from None
    except RuntimeError as exc:   # torch refusing a view its checks should have refused first
        raise CheckpointError(f"{path}: a tensor does not fit its storage ({str(exc)[:120]})") from None


# --------------------------------------------------------------------------- pickled modules


def _attr_dict(module: StandIn, name: str) -> dict:
    value = getattr(module, name, None)
    if value is None:
        return {}
    if not isinstance(value, dict) or any(type(k) is not str for k in value):
        raise CheckpointError(f"the pickled {module.upstream} holds {describe(value)} as {name}, not a dict of "
                              "names")
    return value


def _tensors_of(module: StandIn, name: str, skip: Any = ()) -> list[tuple[str, torch.Tensor]]:
    out = []
    for key, value in _attr_dict(module, name).items():
        if value is None or key in skip:
            continue
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(f"the pickled {module.upstream} holds {describe(value)} as {name[1:-1]} "
                                  f"{key[:60]!r}, not a tensor")
        out.append((key, value))
    return out


def _collect(module: StandIn, prefix: str, out: "OrderedDict[str, torch.Tensor]", visits: list[int]) -> None:
    visits[0] += 1
    if visits[0] > MAX_MODULES:
        raise CheckpointError(f"the pickled model places more than {MAX_MODULES} modules (shared submodules "
                              "counted at every place; refused)")
    skip = getattr(module, "_non_persistent_buffers_set", None)
    skip = frozenset() if skip is None else skip
    if not isinstance(skip, (set, frozenset)):
        raise CheckpointError(f"the pickled {module.upstream} holds {describe(skip)} as its non-persistent "
                              "buffers, not a set")
    for name, value in _tensors_of(module, "_parameters") + _tensors_of(module, "_buffers", skip):
        out[prefix + name] = value
    for name, child in _attr_dict(module, "_modules").items():
        if isinstance(child, StandIn):
            _collect(child, f"{prefix}{name}.", out, visits)


def module_state_dict(module: StandIn, prefix: str = "") -> "OrderedDict[str, torch.Tensor]":
    """The ``state_dict`` a pickled module would give: parameters and persistent buffers, depth first.

    A module whose parameters, buffers or children are not what torch pickles is a :class:`CheckpointError`.
    """
    out: OrderedDict[str, torch.Tensor] = OrderedDict()
    _collect(module, prefix, out, [0])
    return out
