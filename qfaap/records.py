"""Append-only record logs: one JSON object per line, appended and synced one record at a time.

The trials' ``trials.jsonl`` (:class:`qfaap.trials.store.TrialStore`) and
``run-frames``' ``grasps.jsonl`` are such logs. A line reaches the disk
(``flush`` + ``fsync``) before the next record is made, so a killed run loses
at most the record in flight. A torn last line (the
process died while writing it) is cut off when the file is opened again; any
other unreadable line means the file is not ours and is an error. When a key
occurs twice (an errored trial run again with ``--retry-errors``), the later
line wins.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from pathlib import Path
from typing import Any, Iterator, Mapping

from .errors import QfaapError


class RecordsError(QfaapError, ValueError):
    """A record log is unusable (not ours, or a record without its key)."""


#: the most bytes a compressed log may unpack to (the published ones unpack to about 2 MiB): a small gzip
#: file that would unpack to gigabytes stops here, not in the machine's memory
MAX_LOG_BYTES = 1 << 30


def gunzip_bounded(data: bytes, limit: int | None = None) -> bytes:
    """The bytes of a gzip file (one member or several), at most ``limit`` (default :data:`MAX_LOG_BYTES`).

    Raises ``ValueError`` saying why for a stream that is corrupt, truncated or unpacks to more than the limit.
    """
    limit = MAX_LOG_BYTES if limit is None else limit
    parts: list[bytes] = []
    total = 0
    while True:
        unpacker = zlib.decompressobj(wbits=31)   # 31: a gzip header and trailer around the deflate stream
        try:
            part = unpacker.decompress(data, limit - total + 1)
        except zlib.error as exc:
            raise ValueError(f"a corrupt gzip stream ({exc})") from None
        total += len(part)
        if total > limit:
            raise ValueError(f"it unpacks to more than {limit} bytes (refused)")
        if not unpacker.eof:
            raise ValueError("the gzip stream ends early (truncated)")
        parts.append(part)
        data = unpacker.unused_data
        if not data.strip(b"\0"):   # the end, or the zero padding gzip allows after the last member
            return b"".join(parts)


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays turned into Python values and nan/inf into None (strict JSON)."""
    import numpy as np

    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def record_line(record: Mapping[str, Any]) -> str:
    """One record as its log line (strict JSON, compact, newline-terminated)."""
    rec = json_safe(dict(record))
    if "key" not in rec:
        raise RecordsError("a record needs a 'key'")
    return json.dumps(rec, separators=(",", ":"), allow_nan=False) + "\n"


class RecordLog:
    """A JSONL log keyed by each record's ``key``: :meth:`append` one record, :meth:`records` to read back.

    With ``repair=False`` (reading another run's log, as ``--merge`` does) a
    torn last line is skipped but left in the file. A ``.gz`` path (a log kept
    compressed, as the published runs under ``docs/results`` are) is read only:
    never repaired, never appended to. Subclasses name what the log is (``what``)
    and the error it raises (``error``).
    """

    what = "record log"
    error: type[RecordsError] = RecordsError

    def __init__(self, path: str | os.PathLike, *, repair: bool = True):
        self.path = Path(path)
        self.compressed = self.path.suffix == ".gz"
        self.repair = repair and not self.compressed
        self._records: dict[str, dict] = {}
        self._load()

    def _load(self) -> None:
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        if self.compressed:
            try:
                data = gunzip_bounded(data)
            except ValueError as exc:
                raise self.error(f"{self.path}: not a readable gzip file: {exc}") from None
        good_end = 0
        pos = 0
        lineno = 0
        while pos < len(data):
            nl = data.find(b"\n", pos)
            lineno += 1
            if nl < 0:   # no newline: the writer died mid-line; drop it
                break
            line = data[pos:nl]
            if line.strip():
                try:
                    rec = json.loads(line)
                # not JSON, not UTF-8, an int of more than 4300 digits, or nested past Python's stack
                except (ValueError, RecursionError):
                    if data[nl + 1:].strip():
                        raise self.error(f"{self.path}: line {lineno} is not JSON; not a qfaap {self.what}") from None
                    break   # the last line is torn (garbage up to a newline): drop it
                if not isinstance(rec, dict) or "key" not in rec:
                    raise self.error(f"{self.path}: line {lineno} has no key; not a qfaap {self.what}")
                self._records[str(rec["key"])] = rec
            pos = nl + 1
            good_end = pos
        if good_end < len(data) and self.repair:
            with open(self.path, "r+b") as fh:
                fh.truncate(good_end)
                fh.flush()
                os.fsync(fh.fileno())

    def __contains__(self, key: str) -> bool:
        return key in self._records

    def __len__(self) -> int:
        return len(self._records)

    def get(self, key: str) -> dict | None:
        return self._records.get(key)

    def records(self) -> list[dict]:
        return list(self._records.values())

    def __iter__(self) -> Iterator[dict]:
        return iter(self.records())

    def append(self, record: Mapping[str, Any]) -> None:
        """Write one record as one line and make it durable before returning."""
        if self.compressed:
            raise self.error(f"{self.path} is a compressed log: it is read, never appended to")
        line = record_line(record)
        rec = json.loads(line)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "ab") as fh:
            fh.write(line.encode("utf-8"))
            fh.flush()
            os.fsync(fh.fileno())
        self._records[rec["key"]] = rec
