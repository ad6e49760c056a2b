"""Hostile published-model files: ``qfaap import-weights`` refuses each in one line, runs nothing and never hangs.

Every file is written here from raw pickle opcodes and hand-laid zip or legacy streams (nothing hostile is
committed). Each case names the command its pickle would run as ``touch CANARY`` in the working folder, so a
canary file that exists means code from the file ran. Most cases are read in this process through
:func:`~qfaap.models.upstream.read_upstream` (what ``import-weights`` calls); one subprocess then runs the
command's ``main`` on every file of the corpus, and a few files go through ``python -m qfaap`` as a user runs it.
"""

from __future__ import annotations

import io
import json
import pickle
import re
import struct
import subprocess
import sys
import textwrap
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest
import torch

from qfaap.cli import main
from qfaap.errors import CheckpointError
from qfaap.models import safe_pickle
from qfaap.models.torchfile import LEGACY_MAGIC, LEGACY_PROTOCOL, MAX_DEPTH, read_torch_file
from qfaap.models.upstream import read_upstream

CANARY = "CANARY"
COMMAND = f"touch {CANARY}"
HANG_GUARD_S = 5.0        # the bound for one file, start-up included for the subprocess runs


# --------------------------------------------------------------------------- pickle opcodes by hand


def _text(s: str) -> bytes:
    data = s.encode()
    return pickle.BINUNICODE + struct.pack("<I", len(data)) + data


def _int(n: int) -> bytes:
    if -(1 << 31) <= n < 1 << 31:
        return pickle.BININT + struct.pack("<i", n)
    raw = n.to_bytes((n.bit_length() + 8) // 8, "little", signed=True)
    return pickle.LONG1 + bytes([len(raw)]) + raw


def _put(i: int) -> bytes:
    return pickle.LONG_BINPUT + struct.pack("<I", i)


def _get(i: int) -> bytes:
    return pickle.LONG_BINGET + struct.pack("<I", i)


def _global(module: str, name: str) -> bytes:
    return pickle.GLOBAL + f"{module}\n{name}\n".encode()


def _call(module: str, name: str, *args: bytes) -> bytes:
    """``module.name(*args)`` as GLOBAL, the argument tuple and REDUCE (what ``__reduce__`` writes)."""
    return _global(module, name) + pickle.MARK + b"".join(args) + pickle.TUPLE + pickle.REDUCE


def _pickle(body: bytes, proto: int = 2) -> bytes:
    return pickle.PROTO + bytes([proto]) + body + pickle.STOP


def _storage(key: str, numel: int) -> bytes:
    """A storage's persistent id, ``('storage', FloatStorage, key, 'cpu', numel)``, as torch writes it."""
    return (pickle.MARK + _text("storage") + _global("torch", "FloatStorage") + _text(key) + _text("cpu")
            + _int(numel) + pickle.TUPLE + pickle.BINPERSID)


def _tensor(key: str, numel: int) -> bytes:
    """A 1-D float tensor over the whole of storage ``key`` (``torch._utils._rebuild_tensor_v2``)."""
    return _call("torch._utils", "_rebuild_tensor_v2", _storage(key, numel), _int(0),
                 pickle.MARK + _int(numel) + pickle.TUPLE, pickle.MARK + _int(1) + pickle.TUPLE,
                 pickle.NEWFALSE, _call("collections", "OrderedDict"))


def _in_state_dict(value: bytes) -> bytes:
    """``{'conv1.weight': value}``: what a state dict would hold."""
    return pickle.EMPTY_DICT + _text("conv1.weight") + value + pickle.SETITEM


def _shared_pairs(first: bytes, levels: int, pair: Callable[[int], bytes]) -> bytes:
    """``x0 = first``, then ``x[i+1] = (x[i], x[i])`` ``levels`` times through the memo: 2**levels leaves."""
    out = first + _put(0) + pickle.POP
    for i in range(levels):
        out += pair(i) + _put(i + 1) + pickle.POP
    return out + _get(levels)


def _tuple_pair(i: int) -> bytes:
    return _get(i) + _get(i) + pickle.TUPLE2


def _list_pair(i: int) -> bytes:
    return pickle.EMPTY_LIST + pickle.MARK + _get(i) + _get(i) + pickle.APPENDS


# --------------------------------------------------------------------------- the two file layouts


def _zip(pkl: bytes, storages: dict[str, bytes] | None = None, extra: dict[str, bytes] | None = None) -> bytes:
    """torch's zip layout: ``archive/data.pkl``, ``archive/data/<key>`` per storage, stored uncompressed."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr("archive/data.pkl", pkl)
        for key, raw in (storages or {}).items():
            zf.writestr(f"archive/data/{key}", raw)
        for name, raw in (extra or {}).items():
            zf.writestr(name, raw)
    return buf.getvalue()


MAGIC = pickle.dumps(LEGACY_MAGIC, protocol=2)
PROTOCOL = pickle.dumps(LEGACY_PROTOCOL, protocol=2)
SIZES = pickle.dumps({"protocol_version": LEGACY_PROTOCOL, "little_endian": True,
                      "type_sizes": {"short": 2, "int": 4, "long": 4}}, protocol=2)


def _legacy(main_pickle: bytes, keys: tuple[str, ...] = (), storages: bytes = b"", *,
            header: tuple[bytes, bytes, bytes] = (MAGIC, PROTOCOL, SIZES)) -> bytes:
    """torch's legacy stream: magic, protocol and type-size pickles, the pickle, its storage keys, their bytes."""
    return b"".join(header) + main_pickle + pickle.dumps(list(keys), protocol=2) + storages


def _floats(n: int) -> bytes:
    return struct.pack(f"<{n}f", *range(n))


RUN = _call("os", "system", _text(COMMAND))
EVAL_SOURCE = _text(f"__import__('os').system({COMMAND!r})")


# --------------------------------------------------------------------------- the corpus


@dataclass(frozen=True)
class Case:
    """One hostile file: how to write its bytes and what its error must say (a regex)."""

    name: str
    data: Callable[[], bytes]
    refused: str


CORPUS = [
    Case("legacy-magic-runs-a-command", lambda: _legacy(b"", header=(_pickle(RUN), PROTOCOL, SIZES)),
         r"refused to unpickle os\.system in the legacy header's magic number"),
    Case("legacy-type-sizes-run-a-command", lambda: _legacy(b"", header=(MAGIC, PROTOCOL, _pickle(RUN))),
         r"refused to unpickle os\.system in the legacy header's type sizes"),
    Case("memo-bomb-tuples", lambda: _zip(_pickle(_in_state_dict(_shared_pairs(_int(7), 40, _tuple_pair)))),
         r"holds a dict, neither a pickled model nor a state dict"),
    Case("memo-bomb-lists", lambda: _zip(_pickle(_in_state_dict(_shared_pairs(_int(7), 40, _list_pair)))),
         r"holds a dict, neither a pickled model nor a state dict"),
    Case("memo-bomb-shared-tensors",
         lambda: _zip(_pickle(_in_state_dict(_shared_pairs(_tensor("0", 4), 40, _tuple_pair))), {"0": _floats(4)}),
         r"holds a dict, neither a pickled model nor a state dict"),
    Case("memo-bomb-shared-storages",
         lambda: _zip(_pickle(_in_state_dict(_shared_pairs(_storage("0", 4), 40, _list_pair))), {"0": _floats(4)}),
         r"holds a dict, neither a pickled model nor a state dict"),
    Case("list-holds-itself",
         lambda: _zip(_pickle(pickle.EMPTY_LIST + _put(0) + _get(0) + pickle.APPEND)),
         r": a list holds itself \(refused: a self-containing structure\)$"),
    Case("lists-nested-past-the-depth-bound",
         lambda: _zip(_pickle(pickle.EMPTY_LIST * 5000 + pickle.APPEND * 4999)),
         rf"containers nest deeper than {MAX_DEPTH} levels \(refused\)"),
    Case("build-on-an-allowlisted-function",
         lambda: _zip(_pickle(_global("torch._utils", "_rebuild_tensor_v2")
                              + pickle.EMPTY_DICT + _text("pwned") + pickle.NEWTRUE + pickle.SETITEM
                              + pickle.EMPTY_DICT + _text("__qualname__") + _text("pwned") + pickle.SETITEM
                              + pickle.TUPLE2 + pickle.BUILD)),
         r"sets the state of a function \(refused"),
    Case("reduce-builtins-eval", lambda: _zip(_pickle(_call("builtins", "eval", EVAL_SOURCE))),
         r"refused to unpickle builtins\.eval"),
    Case("reduce-builtins-exec", lambda: _zip(_pickle(_call("builtins", "exec", EVAL_SOURCE))),
         r"refused to unpickle builtins\.exec"),
    Case("reduce-subprocess-popen",
         lambda: _legacy(_pickle(_call("subprocess", "Popen", _text(COMMAND)))),
         r"refused to unpickle subprocess\.Popen"),
    Case("reduce-subprocess-check-call",
         lambda: _legacy(_pickle(_call("subprocess", "check_call",
                                       pickle.MARK + _text("touch") + _text(CANARY) + pickle.LIST))),
         r"refused to unpickle subprocess\.check_call"),
    Case("reduce-builtins-getattr",
         lambda: _zip(_pickle(_global("builtins", "getattr") + pickle.MARK
                              + _call("builtins", "__import__", _text("os")) + _text("system") + pickle.TUPLE
                              + pickle.REDUCE + pickle.MARK + _text(COMMAND) + pickle.TUPLE + pickle.REDUCE)),
         r"refused to unpickle builtins\.getattr"),
    Case("reduce-os-system", lambda: _zip(_pickle(RUN)), r"refused to unpickle os\.system"),
    Case("reduce-posix-system", lambda: _zip(_pickle(_call("posix", "system", _text(COMMAND)))),
         r"refused to unpickle posix\.system"),
    Case("reduce-nt-system", lambda: _legacy(_pickle(_call("nt", "system", _text(COMMAND)))),
         r"refused to unpickle nt\.system"),
    Case("stack-global-os-system",
         lambda: _zip(_pickle(_text("os") + _text("system") + pickle.STACK_GLOBAL + _text(COMMAND)
                              + pickle.TUPLE1 + pickle.REDUCE, proto=4)),
         r"refused to unpickle os\.system"),
    Case("inst-os-system", lambda: _zip(pickle.MARK + _text(COMMAND) + pickle.INST + b"os\nsystem\n" + pickle.STOP),
         r"refused to unpickle os\.system"),
    Case("inst-an-allowlisted-class",
         lambda: _zip(pickle.MARK + pickle.INST + b"collections\nOrderedDict\n" + pickle.STOP),
         r"uses the INST opcode \(refused"),
    Case("obj-a-stand-in-class",
         lambda: _zip(_pickle(pickle.MARK + _global("torch.nn.modules.conv", "Conv2d") + pickle.OBJ)),
         r"uses the OBJ opcode \(refused"),
    Case("newobj-ex-a-stand-in-class",
         lambda: _zip(_pickle(_global("torch.nn.modules.conv", "Conv2d") + pickle.EMPTY_TUPLE + pickle.EMPTY_DICT
                              + pickle.NEWOBJ_EX, proto=4)),
         r"uses the NEWOBJ_EX opcode \(refused"),
    Case("bytearray8-declaring-a-terabyte",
         lambda: _zip(_pickle(pickle.BYTEARRAY8 + struct.pack("<Q", 1 << 40), proto=5)),
         r"uses the BYTEARRAY8 opcode \(refused"),
    Case("storage-key-outside-the-archive",
         lambda: _zip(_pickle(_in_state_dict(_tensor("../../etc/passwd", 4))), {"0": _floats(4)}),
         r"a storage is named '\.\./\.\./etc/passwd' \(refused"),
    Case("zip-member-outside-the-archive",
         lambda: _zip(_pickle(pickle.EMPTY_DICT), extra={"../../evil.txt": b"x"}),
         r"a member named '\.\./\.\./evil\.txt' \(refused: a path outside the archive\)"),
    Case("storage-claiming-more-than-the-file",
         lambda: _zip(_pickle(_in_state_dict(_tensor("0", 1 << 40))), {"0": _floats(4)}),
         r"storage 0 claims \d+ bytes, more than the whole file holds"),
]
IDS = [c.name for c in CORPUS]


def _write_corpus(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for case in CORPUS:
        path = folder / f"{case.name}.pt"
        path.write_bytes(case.data())
        paths.append(path)
    return paths


@pytest.fixture
def in_tmp(tmp_path, monkeypatch) -> Path:
    """The test's folder as the working folder, where a command that ran would leave the canary."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("case", CORPUS, ids=IDS)
def test_each_hostile_file_is_refused_in_one_line_and_runs_nothing(in_tmp, case):
    path = in_tmp / f"{case.name}.pt"
    path.write_bytes(case.data())
    assert len(path.read_bytes()) < 64 << 10    # each attack is a small file
    start = time.monotonic()
    with pytest.raises(CheckpointError) as info:
        read_upstream(path)
    assert time.monotonic() - start < HANG_GUARD_S   # a hang guard only, far above the milliseconds it takes
    message = str(info.value)
    assert "\n" not in message and str(path) in message, message
    assert re.search(case.refused, message), message
    assert not (in_tmp / CANARY).exists()


def test_a_memo_bomb_is_rebuilt_once_per_shared_object(in_tmp):
    path = in_tmp / "bomb.pt"
    path.write_bytes(_zip(_pickle(_shared_pairs(_tensor("0", 4), 40, _tuple_pair)), {"0": _floats(4)}))
    obj = read_torch_file(path)
    for _ in range(40):     # every level is one object shared by both slots, not 2**40 copies
        assert type(obj) is tuple and obj[0] is obj[1]
        obj = obj[0]
    assert torch.equal(obj, torch.arange(4, dtype=torch.float32))


def test_build_leaves_the_allowlisted_functions_as_they_were(in_tmp):
    funcs = list(safe_pickle._ALLOWED_CALLABLES.values())
    before = [(f.__qualname__, dict(f.__dict__), f.__defaults__) for f in funcs]
    case = next(c for c in CORPUS if c.name == "build-on-an-allowlisted-function")
    (in_tmp / "build.pt").write_bytes(case.data())
    with pytest.raises(CheckpointError):
        read_torch_file(in_tmp / "build.pt")
    assert [(f.__qualname__, dict(f.__dict__), f.__defaults__) for f in funcs] == before


#: runs ``qfaap.cli.main`` once per file in one process (the start-up of torch paid once), each under a
#: SIGALRM hang guard, and prints one JSON line per file: exit code, stderr, seconds
_DRIVER = textwrap.dedent("""
    import contextlib, io, json, signal, sys, time
    from pathlib import Path
    from qfaap.cli import main

    def hang(signum, frame):
        raise TimeoutError("hang guard")

    signal.signal(signal.SIGALRM, hang)
    guard, files = float(sys.argv[1]), sys.argv[2:]
    for f in files:
        err = io.StringIO()
        start = time.monotonic()
        signal.setitimer(signal.ITIMER_REAL, guard)
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main(["import-weights", f, "--out", f + ".out.pt"])
        except BaseException as exc:
            code = repr(exc)
        signal.setitimer(signal.ITIMER_REAL, 0)
        print(json.dumps({"file": f, "code": code, "stderr": err.getvalue(), "s": time.monotonic() - start}))
""")


def _run(argv: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def _check_cli_refusal(path: Path, code: object, stderr: str, case: Case) -> None:
    lines = stderr.strip().splitlines()
    assert code == 2, (path.name, code, stderr[-2000:])
    assert lines and lines[-1].startswith("error: ") and str(path) in lines[-1], stderr[-2000:]
    assert re.search(case.refused, lines[-1]), lines[-1]
    assert not Path(f"{path}.out.pt").exists() and not (path.parent / "out.pt").exists()


@pytest.mark.slow
def test_the_import_weights_command_refuses_every_file_of_the_corpus(tmp_path):
    paths = _write_corpus(tmp_path / "corpus")
    done = _run([sys.executable, "-c", _DRIVER, str(HANG_GUARD_S), *map(str, paths)], tmp_path,
                timeout=30 + HANG_GUARD_S * len(paths))
    assert done.returncode == 0, done.stderr[-3000:]
    results = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    assert [r["file"] for r in results] == list(map(str, paths))
    for case, path, r in zip(CORPUS, paths, results):
        _check_cli_refusal(path, r["code"], r["stderr"], case)
        assert r["s"] < HANG_GUARD_S
    assert not (tmp_path / CANARY).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["corpus"]   # nothing written beside it either


@pytest.mark.slow
@pytest.mark.parametrize("name", ["legacy-magic-runs-a-command", "memo-bomb-shared-tensors", "list-holds-itself"])
def test_python_m_qfaap_import_weights_as_a_user_runs_it(tmp_path, name):
    case = next(c for c in CORPUS if c.name == name)
    path = tmp_path / f"{name}.pt"
    path.write_bytes(case.data())
    done = _run([sys.executable, "-m", "qfaap", "import-weights", str(path), "--out", str(tmp_path / "out.pt")],
                tmp_path, timeout=HANG_GUARD_S)
    _check_cli_refusal(path, done.returncode, done.stderr, case)
    assert not (tmp_path / CANARY).exists()


def test_eval_reads_a_hostile_checkpoint_weights_only_and_runs_nothing(in_tmp, capsys):
    class RunsACommand:
        def __reduce__(self):
            import os

            return (os.system, (COMMAND,))

    real = in_tmp / "pickled-object.pt"
    torch.save({"format": "qfaap-checkpoint", "state_dict": RunsACommand()}, real)   # torch's own writer
    hand_made = in_tmp / "legacy-magic.pt"
    hand_made.write_bytes(CORPUS[0].data())
    for path in (real, hand_made):
        code = main(["eval", "--checkpoint", str(path), "--dataset", "cornell", "--root", str(in_tmp / "none"),
                     "--out", str(in_tmp / "run")])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err.startswith("error: ") and "\n" not in err, err
        assert str(path) in err and "holds pickled objects other than plain data" in err, err
    assert not (in_tmp / CANARY).exists()
