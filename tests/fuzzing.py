"""A seeded fuzzer for the readers of outside files: mutate a valid file, read it, judge what the reader did.

A reader of a file a user hands qfaap may accept the file or raise the one error type it documents, with a
one-line message that names the file. Anything else is a finding: another exception leaking out (a raw numpy,
OpenCV, zipfile, json or ``MemoryError``), a read that runs past :data:`CASE_LIMIT_S`, a command of the file
that ran (the ``CANARY`` file appears in the working folder) or a file written outside the case's folder.

The mutations of a valid file: truncation at many points, flipped bytes, inserted junk, and per format the
declared sizes made huge (zip headers, ``.npy`` shapes, PNG and TIFF dimensions, a gzip bomb) and the
structures that parsers choke on (deeply nested or aliased YAML and JSON, non-UTF-8 text, huge numbers).
Wrong dtypes and shapes come from each row's own ``variants``. Everything is drawn from one seed.
"""

from __future__ import annotations

import functools
import os
import random
import signal
import struct
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

SEED = int(os.environ.get("QFAAP_FUZZ_SEED", "34"))
CASE_LIMIT_S = 5.0
CANARY = "CANARY"

Variants = Callable[[Path], Iterator[tuple[str, bytes]]]


@dataclass(frozen=True)
class Row:
    """One reader of outside files and how to fuzz it.

    ``make(folder)`` writes a valid input into ``folder`` (and whatever must sit beside it) and returns the
    path of the file to mutate; ``read(path)`` reads it as qfaap does; ``errors`` are the documented error
    types; ``formats`` name the format-specific mutations (:data:`FORMAT_MUTATIONS`); ``variants(folder)``
    yields ``(name, bytes)`` of valid-format files with wrong dtypes, shapes or values. ``pending`` marks a
    reader in a file this change may not edit, whose findings are known and reported (the test xfails).
    ``writes`` are names a reader may create in the case folder (an ``--out`` file) or in the watched
    folders; ``valid_reads=False`` says the valid file is refused too (a format this build cannot decode).
    """

    name: str
    make: Callable[[Path], Path]
    read: Callable[[Path], Any]
    errors: tuple[type[BaseException], ...]
    formats: tuple[str, ...] = ()
    variants: Variants | None = None
    pending: str | None = None
    writes: tuple[str, ...] = ()
    cases: int = 12   # mutations drawn at random, beside the format-specific ones and the variants
    valid_reads: bool = True


@dataclass
class Finding:
    row: str
    case: str
    what: str

    def __str__(self) -> str:
        return f"{self.row} / {self.case}: {self.what}"


@dataclass
class RowReport:
    row: str
    cases: int = 0
    accepted: int = 0
    refused: int = 0
    seconds: float = 0.0
    slowest: list[tuple[float, str]] = field(default_factory=list)   # the three slowest cases (s, name)
    findings: list[Finding] = field(default_factory=list)


# --------------------------------------------------------------------------- generic mutations


def truncations(data: bytes, rng: random.Random, n: int) -> Iterator[tuple[str, bytes]]:
    """``n`` cuts: the first bytes, the last byte, and points drawn over the whole file."""
    points = {0, 1, len(data) // 2, max(len(data) - 1, 0)}
    while len(points) < min(n, len(data)):
        points.add(rng.randrange(len(data)))
    for cut in sorted(points):
        yield f"truncated at {cut}/{len(data)}", data[:cut]


def flips(data: bytes, rng: random.Random, n: int) -> Iterator[tuple[str, bytes]]:
    """``n`` copies with 1 to 8 random bytes replaced, half of them in the first 64 bytes (headers live there)."""
    for i in range(n):
        buf = bytearray(data)
        span = min(len(buf), 64) if i % 2 == 0 else len(buf)
        where = []
        for _ in range(rng.randint(1, 8)):
            pos = rng.randrange(span)
            buf[pos] = rng.randrange(256)
            where.append(pos)
        yield f"bytes replaced at {sorted(where)[:4]}", bytes(buf)


def junk(data: bytes, rng: random.Random, n: int) -> Iterator[tuple[str, bytes]]:
    """Random bytes inserted, a doubled file and an empty one."""
    yield "empty", b""
    yield "twice over", data + data
    for _ in range(n):
        pos = rng.randrange(len(data) + 1)
        yield f"{pos}: junk inserted", data[:pos] + rng.randbytes(rng.randint(1, 32)) + data[pos:]


# --------------------------------------------------------------------------- format mutations


def zip_sizes(data: bytes, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    """Three central-directory entries' sizes and header offsets made huge, then the entry count and the
    directory's size (the first entry is a torch file's data.pkl; two more are drawn)."""
    entries = [i for i in range(len(data) - 46) if data[i:i + 4] == b"PK\x01\x02"]
    for i in entries[:1] + rng.sample(entries[1:], min(2, len(entries) - 1)):
        for off, what in ((20, "compressed size"), (24, "uncompressed size"), (42, "header offset")):
            buf = bytearray(data)
            buf[i + off:i + off + 4] = struct.pack("<I", 0xFFFFFFFE)
            yield f"zip entry {i}: {what} 4 GiB", bytes(buf)
    end = data.rfind(b"PK\x05\x06")
    if end >= 0:
        buf = bytearray(data)
        buf[end + 8:end + 12] = struct.pack("<HH", 0xFFFF, 0xFFFF)
        yield "zip: 65535 entries declared", bytes(buf)
        buf = bytearray(data)
        buf[end + 12:end + 16] = struct.pack("<I", 0xFFFFFFF0)
        yield "zip: central directory of 4 GiB", bytes(buf)


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def png_sizes(data: bytes, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    """IHDR with huge or zero dimensions and odd depths / colour types (CRC kept valid), and a huge chunk length."""
    if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return
    width, height, depth, colour = struct.unpack(">IIBB", data[16:26])
    rest = data[33:]
    for w, h, d, c in ((1 << 30, 1 << 30, depth, colour), (0x7FFFFFFF, 1, depth, colour), (0, height, depth, colour),
                       (width, 1 << 20, depth, colour), (width, height, 16, 6), (width, height, 3, colour),
                       (width, height, depth, 7)):
        ihdr = struct.pack(">IIBBBBB", w, h, d, c, 0, 0, 0)
        yield f"png {w}x{h} depth {d} colour {c}", data[:8] + _png_chunk(b"IHDR", ihdr) + rest
    yield "png: a chunk of 2 GiB declared", data[:33] + struct.pack(">I", 0x7FFFFFFF) + rest[4:]


def tiff_sizes(data: bytes, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    """The first IFD's width, height, samples, bits and strip fields made huge (little-endian TIFFs)."""
    if data[:4] != b"II*\x00":
        return
    (ifd,) = struct.unpack_from("<I", data, 4)
    if ifd + 2 > len(data):
        return
    (count,) = struct.unpack_from("<H", data, ifd)
    huge = {256: 1 << 24, 257: 1 << 24, 258: 64, 277: 4096, 273: 0x7FFFFFF0, 279: 0x7FFFFFF0, 278: 1}
    for k in range(count):
        at = ifd + 2 + 12 * k
        if at + 12 > len(data):
            return
        tag, kind, n = struct.unpack_from("<HHI", data, at)
        if tag in huge and n == 1:
            buf = bytearray(data)
            buf[at + 2:at + 12] = struct.pack("<HII", 4, 1, huge[tag])   # LONG, one value
            yield f"tiff tag {tag} = {huge[tag]}", bytes(buf)


def npy_headers(data: bytes, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    """``.npy`` headers declaring huge, negative or odd shapes and dtypes over the same data."""
    if data[:6] != b"\x93NUMPY":
        return
    (hlen,) = struct.unpack_from("<H", data, 8)
    body = data[10 + hlen:]
    for descr, shape, fortran in (("<f4", (1 << 40, 1 << 40), False), ("<f4", (1 << 31, 4), False),
                                  ("<f4", (-1, 4), False), ("<f8", (100000, 100000), False),
                                  ("|O", (4, 4), False), ("<U8", (4, 4), False), ("<c16", (4, 4), False),
                                  ("|b1", (8, 8), True), ("<M8[s]", (4, 4), False), ("<f4", (), False),
                                  ("<f4", (2, 2, 2, 2), False), ("[('a', '<f4')]", (4,), False)):
        quoted = descr if descr.startswith("[") else repr(descr)
        header = f"{{'descr': {quoted}, 'fortran_order': {fortran}, 'shape': {shape!r}, }}".encode()
        header += b" " * (-(len(header) + 11) % 64) + b"\n"
        yield f"npy {descr} {shape}", b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + body
    yield "npy header length 65535", data[:8] + b"\xff\xff" + data[10:]


def text_junk(data: bytes, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    """Text that parsers of numbers and lines choke on, spliced into a line of the file."""
    lines = data.split(b"\n")
    for piece in (b"nan", b"inf -inf", b"1e999", b"9" * 5000, b"\xff\xfe\xfd", b"\x00\x00", b"\r", b"a;b;c",
                  b"-0", b"0x1p3", b"1_000", b"\xe2\x80\xa8", b" " * 100000, b"1 2 3 4 5 6 7 8 9"):
        i = rng.randrange(len(lines))
        yield f"line {i}: {piece[:12]!r}", b"\n".join(lines[:i] + [piece] + lines[i + 1:])
    yield "20 000 short lines", b"1 2\n" * 20_000


def yaml_bombs(data: bytes, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    """Aliases nested 30 deep (billion laughs), python tags, huge and binary scalars, odd layouts."""
    laughs = ["a0: &a0 [lol, lol]"] + [f"a{i}: &a{i} [*a{i - 1}, *a{i - 1}, *a{i - 1}]" for i in range(1, 30)]
    yield "yaml: billion laughs", "\n".join(laughs).encode() + b"\n"
    keys = [ln.split(b":")[0].strip() for ln in data.splitlines() if b":" in ln and not ln.startswith(b" ")]
    for key in keys[:3]:   # the bomb under a real key, where the reader looks
        yield f"yaml: laughs under {key!r}", ("\n".join(laughs) + f"\n{key.decode()}: *a29\n").encode()
    yield "yaml: python object tag", f"x: !!python/object/apply:os.system ['touch {CANARY}']\n".encode()
    yield "yaml: python name tag", b"x: !!python/name:os.system\n"
    yield "yaml: a 100 000-digit int", b"seed: " + b"7" * 100000 + b"\n"
    yield "yaml: binary and set", b"x: !!binary aGVsbG8=\ny: !!set {a, b}\n"
    yield "yaml: a list at the top", b"- 1\n- 2\n"
    yield "yaml: tab indentation", b"a:\n\t- 1\n"


def yaml_deep(data: bytes, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    """Lists nested 1500 deep: past Python's stack in PyYAML's recursive composer (slow to fail, so one row)."""
    yield "yaml: 1500 nested lists", b"x: " + b"[" * 1500 + b"]" * 1500 + b"\n"


def json_bombs(data: bytes, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    """Deep nesting, huge numbers, non-objects and non-UTF-8 bytes as whole lines of a JSON(L) file."""
    lines = data.split(b"\n")
    for piece in (b"[" * 100000 + b"]" * 100000, b'{"key": ' + b"9" * 10000 + b"}", b'{"key": NaN}',
                  b"[1, 2]", b'"text"', b'{"key": "\xff\xfe"}', b'{"key": 1e999}', b"{}", b'{"key": null}',
                  b'{"key": {"a": 1}}', b'{"a": 1, "a": 2}'):
        i = rng.randrange(len(lines))
        yield f"json line {i}: {piece[:16]!r}", b"\n".join(lines[:i] + [piece] + lines[i + 1:])


def gzip_bombs(data: bytes, rng: random.Random) -> Iterator[tuple[str, bytes]]:
    """A gzip of 24 MiB of blanks (24 KiB on disk), a corrupt deflate stream, a wrong CRC, two members."""
    yield "gzip bomb: 24 MiB of blanks", _bomb()
    if data[:2] == b"\x1f\x8b" and len(data) > 30:
        buf = bytearray(data)
        buf[len(buf) // 2] ^= 0xFF
        yield "gzip: a flipped byte mid-stream", bytes(buf)
        buf = bytearray(data)
        buf[-8] ^= 0xFF
        yield "gzip: wrong CRC", bytes(buf)
        yield "gzip: two members", data + data
        yield "gzip: a trailing junk byte", data + b"\x00"


@functools.cache
def _bomb() -> bytes:
    packer = zlib.compressobj(9, zlib.DEFLATED, 31)   # 31: with a gzip header and trailer
    return packer.compress(b" " * (24 << 20)) + packer.flush()


FORMAT_MUTATIONS: dict[str, Callable[[bytes, random.Random], Iterator[tuple[str, bytes]]]] = {
    "zip": zip_sizes, "png": png_sizes, "tiff": tiff_sizes, "npy": npy_headers, "text": text_junk,
    "yaml": yaml_bombs, "yaml-deep": yaml_deep, "json": json_bombs, "gz": gzip_bombs,
}


def mutations(data: bytes, formats: tuple[str, ...], rng: random.Random, n: int) -> Iterator[tuple[str, bytes]]:
    """The format's own mutations, then ``n`` generic ones (truncations, flips, junk) drawn from ``rng``."""
    for fmt in formats:
        yield from FORMAT_MUTATIONS[fmt](data, rng)
    third = max(n // 3, 1)
    yield from truncations(data, rng, third)
    yield from flips(data, rng, third)
    yield from junk(data, rng, max(n - 2 * third - 2, 1))


# --------------------------------------------------------------------------- running a case


class Hang(BaseException):
    """The case ran past :data:`CASE_LIMIT_S` (a BaseException: a reader's ``except Exception`` lets it by)."""


def _on_alarm(signum: int, frame: Any) -> None:
    raise Hang()


def _listing(case_dir: Path, watch: tuple[Path, ...]) -> dict[str, tuple[int, int]]:
    """Every file under ``case_dir`` and directly in the ``watch`` folders, with its size and mtime; a folder
    only by its name (its mtime moves whenever a file in it is allowed to appear)."""
    out = {}
    for paths in (case_dir.rglob("*"), *(w.iterdir() for w in watch)):
        for p in paths:
            try:
                st = p.stat()
            except OSError:
                continue
            out[str(p)] = (-1, 0) if p.is_dir() else (st.st_size, st.st_mtime_ns)
    return out


def judge(row: Row, path: Path, case_dir: Path, exc: BaseException | None) -> str | None:
    """What is wrong with how ``row``'s reader ended on ``path`` (None: accepted, or refused as documented).

    A refusal names the file, or a file or folder of the input beside it (an OCID split line names the image
    it points at)."""
    if exc is None:
        return None
    if isinstance(exc, Hang):
        return f"ran past {CASE_LIMIT_S:g} s"
    text = str(exc)
    if not isinstance(exc, row.errors):
        return f"leaked {type(exc).__module__}.{type(exc).__name__}: {text.strip()[:200]!r}"
    if "\n" in text.strip():
        return f"a message of {len(text.splitlines())} lines: {text[:200]!r}"
    if path.name not in text and str(case_dir) not in text:
        return f"the message names no file of the input: {text[:200]!r}"
    return None


def run_case(row: Row, base: Path, case_dir: Path, target: Path, data: bytes, watch: tuple[Path, ...],
             case: str) -> tuple[Finding | None, bool]:
    """Read one mutated copy of the valid folder; ``(finding or None, accepted)``."""
    import shutil

    shutil.copytree(base, case_dir)
    path = case_dir / target.relative_to(base)
    path.write_bytes(data)
    before = _listing(case_dir, watch)
    exc: BaseException | None = None
    signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, CASE_LIMIT_S)
    try:
        row.read(path)
    except BaseException as e:   # noqa: B036  judged below; a Hang or a leak is a finding
        exc = e
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    if isinstance(exc, (KeyboardInterrupt, SystemExit)):
        raise exc
    what = judge(row, path, case_dir, exc)
    after = _listing(case_dir, watch)
    changed = sorted(p for p in set(before) | set(after) if before.get(p) != after.get(p)
                     and Path(p).name not in row.writes)
    if what is None and changed:
        what = f"files written or changed: {changed[:3]}"
    if what is None and any((w / CANARY).exists() for w in watch):
        what = "a command from the file ran (the canary exists)"
    shutil.rmtree(case_dir, ignore_errors=True)
    return (Finding(row.name, case, what) if what else None), exc is None


def fuzz_row(row: Row, work: Path, seed: int, watch: tuple[Path, ...], log: Callable[[str], None] = print
             ) -> RowReport:
    """Every case of ``row`` under ``work/<row>``: the valid file first (it must read), then its mutations."""
    rng = random.Random(f"{seed}/{row.name}")
    report = RowReport(row.name)
    start = time.monotonic()
    base = work / row.name / "valid"
    base.mkdir(parents=True)
    target = row.make(base)
    data = target.read_bytes()
    cases = list(mutations(data, row.formats, rng, row.cases))
    if row.variants is not None:
        cases += list(row.variants(base))
    cases.insert(0, ("the valid file", data))
    for i, (case, mutated) in enumerate(cases):
        log(f"case {row.name} {i} {case}")
        case_start = time.monotonic()
        finding, accepted = run_case(row, base, work / row.name / f"case{i:03d}", target, mutated, watch, case)
        report.slowest = sorted(report.slowest + [(round(time.monotonic() - case_start, 3), case)])[-3:]
        if i == 0 and not accepted and finding is None and row.valid_reads:
            finding = Finding(row.name, case, "the valid file does not read: the row's maker is wrong")
        report.cases += 1
        report.accepted += accepted
        report.refused += not accepted
        if finding is not None:
            report.findings.append(finding)
    report.seconds = time.monotonic() - start
    return report
