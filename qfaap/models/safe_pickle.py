"""The allowlist unpickler behind :mod:`qfaap.models.torchfile`: what a pickle in a published file may build.

A pickle is a program for a small stack machine, and the standard unpickler runs whatever callable it names.
This one is the standard library's pure-Python unpickler with its opcode table replaced (docs/security.md):

* a global is one of a short list (the tensor-rebuilding functions, ``OrderedDict``, ``set``, the storage types)
  or a layer or model class of the known grasp projects, which becomes an inert :class:`StandIn`; the header
  pickles of the legacy layout may name no global at all;
* a call (REDUCE) is made only to those functions, each of which checks its own arguments; a class is
  instantiated (NEWOBJ) only as a stand-in, and only stand-ins take a state (BUILD);
* INST, OBJ, NEWOBJ_EX, the extension registry, out-of-band buffers and BYTEARRAY8 (which allocates the length
  it declares before reading a byte), none of which torch writes, are refused;
* dict keys and set members are numbers or strings, so hashing them costs their length (a tuple nested
  through the memo hashes in time exponential in its depth);
* a pickle longer than :data:`MAX_PICKLE_BYTES` is refused before it is run to its end.

Every refusal is a :class:`Refused` (a :class:`~qfaap.errors.CheckpointError`) saying what was refused, and
anything else wrong a plain ``CheckpointError``; the caller adds the file.
"""

from __future__ import annotations

import io
import pickle
import struct
import types
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable

import torch

from ..errors import CheckpointError

#: the longest pickle read: the pure-Python unpickler needs up to about 0.7 s per MiB of the costliest opcodes
#: (a million empty lists), and a whole pickled grasp network is tens of KiB (the GR-ConvNet authors' is 21 KiB;
#: a state dict's pickle takes about 100 bytes per tensor)
MAX_PICKLE_BYTES = 2 << 20
#: the most dimensions a tensor may have (torch's own limit is 64)
MAX_DIMS = 32
_MAX_EXTENT = 1 << 62     # a size, stride or offset above this overflows torch's int64 index arithmetic

_KEY_TYPES = (str, int, float, bool, type(None), bytes)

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


def describe(obj: Any) -> str:
    """A short, cheap description of a pickled value for an error message (never its full repr)."""
    if isinstance(obj, str):
        return repr(obj[:60])
    if type(obj) is int and obj.bit_length() > 128:   # a pickled int may have millions of digits
        return f"an int of {obj.bit_length()} bits"
    if type(obj) in (int, float, bool, type(None)):
        return repr(obj)[:40]
    if isinstance(obj, type):
        return getattr(obj, "upstream", None) or f"{obj.__module__}.{obj.__qualname__}"
    if isinstance(obj, StandIn):
        return f"a pickled {obj.upstream}"
    return f"a {type(obj).__name__}"


class StandIn:
    """An inert object in place of a pickled module: its pickled attributes, nothing that runs.

    ``upstream`` names the class the file meant (``"torch.nn.modules.conv.Conv2d"``).
    """

    upstream = "?"

    def __setstate__(self, state: Any) -> None:
        if type(state) is tuple and len(state) == 2:   # (dict, slot state)
            parts = [s for s in state if s is not None]
            if any(type(s) is not dict for s in parts):
                raise CheckpointError(f"the pickled {self.upstream} holds a state that is not a dict")
            state = {k: v for part in parts for k, v in part.items()}
        if type(state) is not dict:
            raise CheckpointError(f"the pickled {self.upstream} holds a state of type {type(state).__name__}")
        for key in state:
            if type(key) is not str or (key.startswith("__") and key.endswith("__")) or key == "upstream":
                raise Refused(f"the pickled {self.upstream} sets the attribute {describe(key)} "
                                      "(refused: a stand-in takes plain attributes only)")
        self.__dict__.update(state)

    def __repr__(self) -> str:
        return f"<stand-in for {self.upstream}>"


_STAND_INS: dict[str, type[StandIn]] = {}


#: the most stand-in classes made in one process: a published network uses about twenty, and each distinct
#: ``torch.nn.modules.<anything>.Conv2d`` a hostile pickle names would otherwise make one more
MAX_STAND_IN_CLASSES = 4096


def _stand_in(module: str, name: str) -> type[StandIn]:
    full = f"{module}.{name}"
    if full not in _STAND_INS:
        if len(_STAND_INS) >= MAX_STAND_IN_CLASSES:
            raise Refused(f"the pickle names more than {MAX_STAND_IN_CLASSES} distinct layer classes (refused)")
        _STAND_INS[full] = type(name, (StandIn,), {"upstream": full})
    return _STAND_INS[full]


class _StateDict(OrderedDict):
    """What the pickle's ``collections.OrderedDict`` builds: torch gives a state dict a ``_metadata`` state,
    which is dropped (a conversion loads into a fresh qfaap model with its own version records)."""


@dataclass(eq=False)
class StorageRef:
    """A storage the pickle refers to; its bytes arrive after (legacy) or beside (zip) the pickle.

    ``offset`` and ``numel`` pick a legacy storage view out of its root storage.
    """

    key: str
    dtype: torch.dtype
    numel: int
    offset: int = 0
    data: torch.Tensor | None = None    # the root storage's elements, 1-D, once read


@dataclass(eq=False)
class TensorRef:
    """A tensor the pickle rebuilds: a view of a storage (checked against its bytes when those are read)."""

    storage: StorageRef
    offset: int
    size: tuple[int, ...]
    stride: tuple[int, ...]


def _index_tuple(value: Any, what: str) -> tuple[int, ...]:
    if type(value) is not tuple or len(value) > MAX_DIMS or any(
            type(v) is not int or not 0 <= v < _MAX_EXTENT for v in value):
        raise CheckpointError(f"a tensor's {what} is {describe(value)}, not up to {MAX_DIMS} non-negative ints")
    return value


def _rebuild_tensor(storage: Any, storage_offset: Any, size: Any, stride: Any, *rest: Any) -> TensorRef:
    if not isinstance(storage, StorageRef):
        raise CheckpointError(f"a tensor is rebuilt from {describe(storage)}, not from a storage")
    if type(storage_offset) is not int or not 0 <= storage_offset < _MAX_EXTENT:
        raise CheckpointError(f"a tensor's storage offset is {describe(storage_offset)}")
    size, stride = _index_tuple(size, "size"), _index_tuple(stride, "stride")
    if len(size) != len(stride):
        raise CheckpointError(f"a tensor has {len(size)} sizes but {len(stride)} strides")
    return TensorRef(storage, storage_offset, size, stride)


def _rebuild_parameter(data: Any, *rest: Any) -> TensorRef:
    if not isinstance(data, TensorRef):
        raise CheckpointError(f"a parameter is rebuilt from {describe(data)}, not from a tensor")
    return data


def _ordered_dict(*args: Any) -> _StateDict:
    if args:
        raise CheckpointError("collections.OrderedDict is called with arguments (torch pickles it empty, then "
                              "fills it)")
    return _StateDict()


def _members(args: tuple, what: str) -> Any:
    if not args:
        return ()
    if len(args) != 1 or type(args[0]) not in (list, tuple):
        raise CheckpointError(f"builtins.{what} is called with {len(args)} arguments, not one list")
    for item in args[0]:
        if type(item) not in _KEY_TYPES:
            raise Refused(f"a {what} holds {describe(item)} (refused: set members here are numbers or "
                                  "strings)")
    return args[0]


def _set(*args: Any) -> set:
    return set(_members(args, "set"))


def _frozenset(*args: Any) -> frozenset:
    return frozenset(_members(args, "frozenset"))


def _size(*args: Any) -> tuple[int, ...]:
    if len(args) != 1:
        raise CheckpointError(f"torch.Size is called with {len(args)} arguments, not one tuple")
    return _index_tuple(args[0], "size")


_ALLOWED_CALLABLES: dict[tuple[str, str], Callable[..., Any]] = {
    ("collections", "OrderedDict"): _ordered_dict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_tensor"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
    ("builtins", "set"): _set, ("__builtin__", "set"): _set,
    ("builtins", "frozenset"): _frozenset, ("__builtin__", "frozenset"): _frozenset,
    ("torch", "Size"): _size,
}
_CALLABLE_NAMES = {id(f): f"{m}.{n}" for (m, n), f in _ALLOWED_CALLABLES.items()}


def _opcode(name: str) -> int:
    return getattr(pickle, name)[0]


_BINGET, _LONG_BINPUT, _BINPUT, _BININT1, _EMPTY_TUPLE, _MARK, _NEWFALSE = map(
    _opcode, ("BINGET", "LONG_BINPUT", "BINPUT", "BININT1", "EMPTY_TUPLE", "MARK", "NEWFALSE"))
_unpack_u32 = struct.Struct("<I").unpack


_PLAIN_OPS = (
    "PROTO", "MARK", "POP", "POP_MARK", "DUP", "NONE", "NEWTRUE", "NEWFALSE", "INT", "BININT",
    "BININT1", "BININT2", "LONG", "LONG1", "LONG4", "FLOAT", "BINFLOAT", "STRING", "BINSTRING", "SHORT_BINSTRING",
    "UNICODE", "BINUNICODE", "SHORT_BINUNICODE", "BINUNICODE8", "BINBYTES", "SHORT_BINBYTES", "BINBYTES8",
    "EMPTY_LIST", "LIST", "EMPTY_TUPLE", "TUPLE", "TUPLE1", "TUPLE2", "TUPLE3", "EMPTY_DICT",
    "EMPTY_SET", "GET", "BINGET", "LONG_BINGET", "PUT", "BINPUT", "LONG_BINPUT", "MEMOIZE", "GLOBAL",
    "STACK_GLOBAL", "PERSID", "BINPERSID")
_OPCODE_NAMES = {_opcode(n): n for n in dir(pickle) if n.isupper() and isinstance(getattr(pickle, n), bytes)
                 and len(getattr(pickle, n)) == 1 and _opcode(n) in pickle._Unpickler.dispatch}


def _refuse_opcode(self: "SafeUnpickler", code: int) -> None:
    name = _OPCODE_NAMES.get(code)
    if name is None:
        raise CheckpointError(f"{self.what} holds the byte 0x{code:02x} where an opcode belongs: not a pickle")
    raise Refused(f"{self.what} uses the {name} opcode (refused: torch never writes it)")


def _checked_key(key: Any) -> Any:
    if type(key) not in _KEY_TYPES:
        raise Refused(f"a dict key is {describe(key)} (refused: dict keys here are numbers or strings)")
    return key


class Refused(CheckpointError):
    """The pickle asks for something the allowlist refuses (a global, an opcode, a call, a state, a record)."""


class GlobalRefused(Refused):
    """A pickle names a global that is not on the allowlist (the message names it)."""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return (text.splitlines()[0] if text else type(exc).__name__)[:120]


class SafeUnpickler(pickle._Unpickler):
    """One pickle of a published file, read by the allowlist (see the module docstring).

    ``storage_ref`` turns a storage's persistent id into a :class:`StorageRef`; without it (a header pickle)
    no global and no persistent id is accepted. ``what`` names the pickle in errors. The pickle starts at
    ``start`` of ``data``; ``limit`` is the longest it may be (the bytes past it are not even copied).
    """

    dispatch: dict[int, Callable[["SafeUnpickler"], None]] = {}

    def __init__(self, data: bytes, what: str, storage_ref: Callable[[tuple], StorageRef] | None = None, *,
                 start: int = 0, limit: int = MAX_PICKLE_BYTES) -> None:
        self.limit = limit
        self.cut = len(data) - start > limit
        if self.cut:
            self.start, self.stream = 0, io.BytesIO(data[start:start + limit])
        else:   # a BytesIO over a bytes object shares its buffer: a legacy file's pickles are read in place
            self.start, self.stream = start, io.BytesIO(data)
            self.stream.seek(start)
        super().__init__(self.stream)
        self.what = what
        self.storage_ref = storage_ref

    def find_class(self, module: str, name: str) -> Any:
        full = f"{module[:100]}.{name[:100]}"
        if self.storage_ref is None:
            raise GlobalRefused(f"refused to unpickle {full} in {self.what} (a header names no global)")
        if (module, name) in _ALLOWED_CALLABLES:
            return _ALLOWED_CALLABLES[(module, name)]
        if module in ("torch", "torch.storage") and name in _STORAGE_DTYPES:
            return _STORAGE_DTYPES[name]
        if (module.startswith("torch.nn.modules.") and name in TORCH_LAYERS) or (module, name) in UPSTREAM_CLASSES:
            return _stand_in(module, name)
        raise GlobalRefused(f"refused to unpickle {full}; qfaap reads only tensors, plain containers and the "
                            "known grasp-model classes (nothing from the file is run)")

    def persistent_load(self, pid: Any) -> Any:
        if self.storage_ref is None or type(pid) is not tuple or not pid or type(pid[0]) is not str:
            raise Refused(f"{self.what} holds a persistent record of {describe(pid)} (refused)")
        if pid[0] == "module" and len(pid) == 4:
            # legacy files record each pickled class with its source text (for torch's change warning); the
            # class itself came through find_class, the text is never run
            cls = pid[1]
            if not (isinstance(cls, type) and issubclass(cls, StandIn)):
                raise Refused(f"{self.what} records a module of {describe(cls)} (refused)")
            return cls
        if pid[0] != "storage":
            raise Refused(f"unknown persistent record {describe(pid[0])} (refused)")
        return self.storage_ref(pid)

    def load(self) -> Any:
        """Run the pickle through the opcode table and return its object.

        Reads go straight to the in-memory stream: frames (protocol 4) only group the opcodes that follow
        for buffered reading, so they need no unframer, and the standard one costs a Python call per read.
        """
        self.read, self.readline, self.readinto = self.stream.read, self.stream.readline, self.stream.readinto
        self.metastack, self.stack, self.proto = [], [], 0
        self.append = append = self.stack.append
        read, dispatch, memo = self.read, self.dispatch, self.memo
        try:
            # the memo and small-constant opcodes, three in four of a pickled model's, are run inline (a Python
            # call each costs as much as the work); an empty read ends in IndexError, a bad memo index in
            # KeyError, both reported as a truncated pickle
            while True:
                code = read(1)[0]
                if code == _BINGET:
                    append(memo[read(1)[0]])
                elif code == _LONG_BINPUT:
                    memo[_unpack_u32(read(4))[0]] = self.stack[-1]
                elif code == _BINPUT:
                    memo[read(1)[0]] = self.stack[-1]
                elif code == _BININT1:
                    append(read(1)[0])
                elif code == _EMPTY_TUPLE:
                    append(())
                elif code == _MARK:
                    self.metastack.append(self.stack)
                    self.stack = []
                    self.append = append = self.stack.append
                elif code == _NEWFALSE:
                    append(False)
                else:
                    dispatch[code](self)
                    append = self.append   # MARK and the opcodes that pop to it change the stack
        except _Stop as stop:
            return stop.value

    def load_checked(self) -> Any:
        """The pickle's object; any failure is a one-line :class:`CheckpointError`."""
        try:
            return self.load()
        except CheckpointError:
            raise
        except Exception as exc:   # truncated streams raise EOFError, UnpicklingError, struct errors ...
            if self.cut and self.consumed >= self.limit:
                raise CheckpointError(f"{self.what} runs past {self.limit} bytes (refused: a grasp network's "
                                      "pickle is far smaller)") from None
            raise CheckpointError(f"{self.what} is truncated or not a pickle ({type(exc).__name__}: "
                                  f"{_first_line(exc)})") from None

    @property
    def consumed(self) -> int:
        """How many bytes the pickle took (where the next part of a legacy file starts)."""
        return self.stream.tell() - self.start


class _Stop(Exception):
    """The STOP opcode: the pickle's object is on top of the stack."""

    def __init__(self, value: Any) -> None:
        super().__init__()
        self.value = value


def _load_stop(self: SafeUnpickler) -> None:
    raise _Stop(self.stack.pop())


def _load_frame(self: SafeUnpickler) -> None:
    if len(self.read(8)) != 8:
        raise EOFError("the pickle ends inside a FRAME opcode")


def _load_reduce(self: SafeUnpickler) -> None:
    args = self.stack.pop()
    func = self.stack[-1]
    name = _CALLABLE_NAMES.get(id(func)) if type(func) is types.FunctionType else None
    if name is None:
        raise Refused(f"{self.what} calls {describe(func)} (refused: only the tensor-rebuilding "
                              "functions, OrderedDict, set and torch.Size are called)")
    if type(args) is not tuple:
        raise CheckpointError(f"{self.what} calls {name} with {describe(args)} for its arguments")
    try:
        self.stack[-1] = func(*args)
    except TypeError:
        raise CheckpointError(f"{name} is called with {len(args)} arguments, which it does not take") from None


def _load_newobj(self: SafeUnpickler) -> None:
    args = self.stack.pop()
    cls = self.stack.pop()
    if not (isinstance(cls, type) and issubclass(cls, StandIn)):
        raise Refused(f"{self.what} instantiates {describe(cls)} (refused: only the known model "
                              "classes, as inert stand-ins)")
    if type(args) is not tuple or args:
        raise Refused(f"{self.what} instantiates {cls.upstream} with arguments (refused)")
    self.append(cls.__new__(cls))


def _load_build(self: SafeUnpickler) -> None:
    state = self.stack.pop()
    inst = self.stack[-1]
    if isinstance(inst, StandIn):
        StandIn.__setstate__(inst, state)
    elif type(inst) is _StateDict:
        if state is not None and type(state) is not dict:
            raise Refused(f"{self.what} gives an OrderedDict a state of {describe(state)} (refused)")
    else:
        raise Refused(f"{self.what} sets the state of {describe(inst)} (refused: only pickled modules "
                              "take a state)")


def _target(self: SafeUnpickler, kinds: tuple[type, ...], op: str) -> Any:
    target = self.stack[-1]
    if type(target) not in kinds:
        raise Refused(f"{self.what} applies {op} to {describe(target)} (refused)")
    return target


def _load_append(self: SafeUnpickler) -> None:
    value = self.stack.pop()
    _target(self, (list,), "APPEND").append(value)


def _load_appends(self: SafeUnpickler) -> None:
    items = self.pop_mark()
    _target(self, (list,), "APPENDS").extend(items)


def _load_setitem(self: SafeUnpickler) -> None:
    value = self.stack.pop()
    key = self.stack.pop()
    _target(self, (dict, _StateDict), "SETITEM")[_checked_key(key)] = value


def _pairs(items: list) -> Any:
    if len(items) % 2:
        raise CheckpointError("a dict is given an odd number of keys and values")
    return zip(map(_checked_key, items[::2]), items[1::2])


def _load_setitems(self: SafeUnpickler) -> None:
    items = self.pop_mark()
    _target(self, (dict, _StateDict), "SETITEMS").update(_pairs(items))


def _load_dict(self: SafeUnpickler) -> None:
    self.append(dict(_pairs(self.pop_mark())))


def _load_additems(self: SafeUnpickler) -> None:
    items = self.pop_mark()
    _target(self, (set,), "ADDITEMS").update(_members((items,), "set"))


def _load_frozenset(self: SafeUnpickler) -> None:
    self.append(frozenset(_members((self.pop_mark(),), "frozenset")))


def _load_inst(self: SafeUnpickler) -> None:
    module = self.readline()[:-1].decode("ascii")
    name = self.readline()[:-1].decode("ascii")
    self.find_class(module, name)   # names a global it refuses; a known one is refused for the opcode below
    _refuse_opcode(self, _opcode("INST"))


def _dispatch_table() -> dict[int, Callable[[SafeUnpickler], None]]:
    """Every byte refused, then the plain opcodes of the standard unpickler, then the checked ones."""
    base = pickle._Unpickler.dispatch
    table: dict[int, Callable[[SafeUnpickler], None]] = {
        code: (lambda self, code=code: _refuse_opcode(self, code)) for code in range(256)}
    table.update({_opcode(name): base[_opcode(name)] for name in _PLAIN_OPS})
    table.update({
        _opcode("REDUCE"): _load_reduce, _opcode("NEWOBJ"): _load_newobj, _opcode("BUILD"): _load_build,
        _opcode("APPEND"): _load_append, _opcode("APPENDS"): _load_appends, _opcode("SETITEM"): _load_setitem,
        _opcode("SETITEMS"): _load_setitems, _opcode("DICT"): _load_dict, _opcode("ADDITEMS"): _load_additems,
        _opcode("FROZENSET"): _load_frozenset, _opcode("INST"): _load_inst, _opcode("STOP"): _load_stop,
        _opcode("FRAME"): _load_frame,
    })
    return table


SafeUnpickler.dispatch = _dispatch_table()
