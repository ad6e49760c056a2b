"""Reading published torch files without running them: whole pickled models and state dicts, old and new formats.

``torch.load`` of a pickled whole model imports the author's classes and may
run any code the file names. :func:`read_torch_file` instead unpickles with an
allowlist: tensors are rebuilt by this module from their raw storages, the
layer and model classes of the known upstream projects become inert
:class:`StandIn` objects that only hold their pickled attributes, and any other
global (``os.system``, ``builtins.eval``, an unknown class) stops the read with
a one-line :class:`~qfaap.errors.CheckpointError` naming it. Both of torch's
file layouts are read: the zip archive (torch >= 1.6) and the legacy stream
(a magic number, the pickle, then every storage's bytes), in which the GR-ConvNet
and GG-CNN authors published their models.
"""

from __future__ import annotations

import io
import pickle
import struct
import zipfile
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import torch

from ..errors import CheckpointError

LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
LEGACY_PROTOCOL = 1001

_STORAGE_DTYPES: dict[str, torch.dtype] = {
    "FloatStorage": torch.float32, "DoubleStorage": torch.float64, "HalfStorage": torch.float16,
    "BFloat16Storage": torch.bfloat16, "LongStorage": torch.int64, "IntStorage": torch.int32,
    "ShortStorage": torch.int16, "CharStorage": torch.int8, "ByteStorage": torch.uint8, "BoolStorage": torch.bool,
    "UntypedStorage": torch.uint8,
}

#: layer classes of torch.nn that published grasp models are built from (as inert stand-ins, never imported)
TORCH_LAYERS = frozenset({
    "Conv2d", "ConvTranspose2d", "BatchNorm2d", "Dropout", "Dropout2d", "ReLU", "LeakyReLU", "Sigmoid", "Tanh",
    "MaxPool2d", "AvgPool2d", "AdaptiveAvgPool2d", "Upsample", "UpsamplingBilinear2d", "UpsamplingNearest2d",
    "Sequential", "ModuleList", "Linear", "Identity", "LayerNorm", "GELU", "Softmax", "Flatten",
})

#: model classes of the upstream projects whose whole pickled models qfaap converts (module, class name)
UPSTREAM_CLASSES = frozenset({
    ("inference.models.grconvnet3", "GenerativeResnet"),   # skumra/robotic-grasping, GR-ConvNet
    ("inference.models.grconvnet3", "ResidualBlock"),
    ("inference.models.grasp_model", "ResidualBlock"),
    ("inference.models.grasp_model", "GraspModel"),
    ("inference.models.grconvnet", "GenerativeResnet"),    # clee-jaist/QFAAP, GR-ConvNet
    ("inference.models.ggcnn", "GenerativeResnet"),        # clee-jaist/QFAAP, GG-CNN
    ("inference.models.ggcnn2", "GenerativeResnet"),       # clee-jaist/QFAAP, GG-CNN2
    ("models.ggcnn", "GGCNN"),                             # dougsm/ggcnn
    ("models.ggcnn2", "GGCNN2"),
})


class StandIn:
    """An inert object in place of a pickled module: its pickled attributes, nothing that runs.

    ``upstream`` names the class the file meant (``"torch.nn.modules.conv.Conv2d"``).
    """

    upstream = "?"

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:   # (dict, slot state)
            state = {**(state[0] or {}), **(state[1] or {})}
        if not isinstance(state, dict):
            raise CheckpointError(f"the pickled {self.upstream} holds a state of type {type(state).__name__}")
        self.__dict__.update(state)

    def __repr__(self) -> str:
        return f"<stand-in for {self.upstream}>"


_STAND_INS: dict[str, type[StandIn]] = {}


def _stand_in(module: str, name: str) -> type[StandIn]:
    full = f"{module}.{name}"
    if full not in _STAND_INS:
        _STAND_INS[full] = type(name, (StandIn,), {"upstream": full})
    return _STAND_INS[full]


@dataclass
class _StorageRef:
    """A storage the pickle refers to; its bytes arrive after (legacy) or beside (zip) the pickle."""

    key: str
    dtype: torch.dtype
    numel: int
    offset: int = 0          # a legacy view into a root storage: its first element
    data: torch.Tensor | None = None


@dataclass
class _TensorRef:
    storage: _StorageRef
    offset: int
    size: tuple[int, ...]
    stride: tuple[int, ...]


def _rebuild_tensor(storage, storage_offset, size, stride, *rest) -> _TensorRef:
    return _TensorRef(storage, int(storage_offset), tuple(size), tuple(stride))


def _rebuild_parameter(data, *rest):
    return data


_ALLOWED_CALLABLES: dict[tuple[str, str], Any] = {
    ("collections", "OrderedDict"): OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_tensor"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
    ("builtins", "set"): set, ("__builtin__", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("torch", "Size"): tuple,
}


class _SafeUnpickler(pickle.Unpickler):
    def __init__(self, file, source: str, storage_ref: Callable[[tuple], _StorageRef]):
        super().__init__(file)
        self.source = source
        self._storage_ref = storage_ref

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED_CALLABLES:
            return _ALLOWED_CALLABLES[(module, name)]
        if module in ("torch", "torch.storage") and name in _STORAGE_DTYPES:
            return _STORAGE_DTYPES[name]
        if (module.startswith("torch.nn.modules.") and name in TORCH_LAYERS) or (module, name) in UPSTREAM_CLASSES:
            return _stand_in(module, name)
        raise CheckpointError(
            f"{self.source}: refused to unpickle {module}.{name}; qfaap reads only tensors, plain containers and "
            "the known grasp-model classes (nothing from the file is run)")

    def persistent_load(self, pid: Any) -> Any:
        if isinstance(pid, tuple) and len(pid) > 1 and pid[0] == "module":
            # legacy files record each pickled class with its source text (for torch's change warning);
            # the class itself came through find_class, the text is never run
            return pid[1]
        if not isinstance(pid, tuple) or not pid or pid[0] != "storage":
            raise CheckpointError(f"{self.source}: unknown persistent record {str(pid)[:60]!r}")
        return self._storage_ref(pid)


def _unpickle(data: io.BufferedIOBase, source: str, storage_ref: Callable[[tuple], _StorageRef]) -> Any:
    try:
        return _SafeUnpickler(data, source, storage_ref).load()
    except CheckpointError:
        raise
    except Exception as exc:   # truncated streams raise EOFError, UnpicklingError, struct errors ...
        raise CheckpointError(f"{source} is truncated or not a torch file ({type(exc).__name__}: "
                              f"{str(exc)[:120]})") from None


def _read_zip(path: Path) -> Any:
    source = str(path)
    with zipfile.ZipFile(path) as zf:
        pickles = [n for n in zf.namelist() if n.endswith("/data.pkl") or n == "data.pkl"]
        if not pickles:
            raise CheckpointError(f"{source} is a zip archive without data.pkl: not a torch file")
        prefix = pickles[0][: -len("data.pkl")]
        refs: dict[str, _StorageRef] = {}

        def storage_ref(pid: tuple) -> _StorageRef:
            _, dtype, key, _location, numel = pid[:5]
            if not isinstance(dtype, torch.dtype):
                raise CheckpointError(f"{source}: storage {key} of an unknown type")
            ref = refs.setdefault(str(key), _StorageRef(str(key), dtype, int(numel)))
            return ref

        obj = _unpickle(io.BytesIO(zf.read(pickles[0])), source, storage_ref)
        for key, ref in refs.items():
            try:
                raw = zf.read(f"{prefix}data/{key}")
            except KeyError:
                raise CheckpointError(f"{source} lacks the bytes of storage {key} (truncated?)") from None
            ref.data = _storage_tensor(raw, ref, source)
    return obj


def _storage_tensor(raw: bytes, ref: _StorageRef, source: str) -> torch.Tensor:
    itemsize = torch.empty((), dtype=ref.dtype).element_size()
    if len(raw) < ref.numel * itemsize:
        raise CheckpointError(f"{source}: storage {ref.key} holds {len(raw)} bytes, "
                              f"{ref.numel * itemsize} expected (truncated?)")
    buf = bytearray(raw[:ref.numel * itemsize])
    return torch.frombuffer(buf, dtype=ref.dtype) if buf else torch.empty(0, dtype=ref.dtype)


def _read_legacy(path: Path) -> Any:
    source = str(path)
    f = io.BytesIO(path.read_bytes())
    try:
        magic, protocol = pickle.load(f), pickle.load(f)
        pickle.load(f)   # the saving machine's type sizes: plain ints and bools
    except Exception:
        raise CheckpointError(f"{source} is not a torch file (neither a zip archive nor torch's legacy "
                              "stream)") from None
    if magic != LEGACY_MAGIC or protocol != LEGACY_PROTOCOL:
        raise CheckpointError(f"{source} is not a torch file (neither a zip archive nor torch's legacy stream)")
    roots: dict[str, _StorageRef] = {}
    views: list[_StorageRef] = []

    def storage_ref(pid: tuple) -> _StorageRef:
        _, dtype, key, _location, numel, view = (tuple(pid) + (None,))[:6]
        if not isinstance(dtype, torch.dtype):
            raise CheckpointError(f"{source}: storage {key} of an unknown type")
        root = roots.setdefault(str(key), _StorageRef(str(key), dtype, int(numel)))
        if view is None:
            return root
        _view_key, offset, view_numel = view
        ref = _StorageRef(str(key), dtype, int(view_numel), offset=int(offset))
        views.append(ref)
        return ref

    obj = _unpickle(f, source, storage_ref)
    keys = _unpickle(f, source, storage_ref)
    for key in keys:
        ref = roots.get(str(key))
        if ref is None:
            raise CheckpointError(f"{source}: storage {key} is listed but never used")
        head = f.read(8)
        if len(head) < 8:
            raise CheckpointError(f"{source} ends before the bytes of storage {key} (truncated)")
        (numel,) = struct.unpack("<q", head)
        itemsize = torch.empty((), dtype=ref.dtype).element_size()
        ref.data = _storage_tensor(f.read(numel * itemsize), _StorageRef(ref.key, ref.dtype, numel), source)
    for view in views:
        root = roots[view.key]
        view.data = None if root.data is None else root.data[view.offset:view.offset + view.numel]
    return obj


def _materialise(obj: Any, seen: dict[int, Any]) -> Any:
    """Replace every tensor record by a real tensor (copied out of its storage), through containers and stand-ins."""
    if isinstance(obj, _TensorRef):
        data = obj.storage.data
        if data is None:
            raise CheckpointError(f"storage {obj.storage.key} has no bytes in the file (truncated?)")
        return torch.as_strided(data, obj.size, obj.stride, obj.offset).clone()
    if id(obj) in seen:
        return seen[id(obj)]
    if isinstance(obj, dict):
        out = type(obj)() if isinstance(obj, OrderedDict) else {}
        seen[id(obj)] = out
        for k, v in obj.items():
            out[k] = _materialise(v, seen)
        return out
    if isinstance(obj, (list, tuple)):
        return type(obj)(_materialise(v, seen) for v in obj)
    if isinstance(obj, StandIn):
        seen[id(obj)] = obj
        for k, v in list(obj.__dict__.items()):
            obj.__dict__[k] = _materialise(v, seen)
        return obj
    return obj


def read_torch_file(path: str | Path) -> Any:
    """The object a torch file holds, read without running anything from it (see the module docstring).

    Returns plain containers, tensors and :class:`StandIn` objects for pickled modules.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"weights file not found: {path}")
    obj = _read_zip(path) if zipfile.is_zipfile(path) else _read_legacy(path)
    try:
        return _materialise(obj, {})
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    except RuntimeError as exc:   # a stride or offset that runs past its storage
        raise CheckpointError(f"{path}: a tensor does not fit its storage ({str(exc)[:120]})") from None


def module_state_dict(module: StandIn, prefix: str = "") -> "OrderedDict[str, torch.Tensor]":
    """The ``state_dict`` a pickled module would give: parameters and persistent buffers, depth first."""
    out: OrderedDict[str, torch.Tensor] = OrderedDict()
    skip = set(getattr(module, "_non_persistent_buffers_set", ()) or ())
    for name, value in (getattr(module, "_parameters", None) or {}).items():
        if value is not None:
            out[prefix + name] = value
    for name, value in (getattr(module, "_buffers", None) or {}).items():
        if value is not None and name not in skip:
            out[prefix + name] = value
    for name, child in (getattr(module, "_modules", None) or {}).items():
        if isinstance(child, StandIn):
            out.update(module_state_dict(child, f"{prefix}{name}."))
    return out
