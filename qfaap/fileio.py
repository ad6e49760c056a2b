"""Atomic file writes: a finished file is either complete or absent.

Every artefact (checkpoints, patches, CSVs, dataset files) goes through these,
so a killed run never leaves a truncated file that a resume would trust.
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import tempfile
import tokenize
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from .errors import ConfigError


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` to memory, then an atomic write (no half-written checkpoints)."""
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_imwrite(path: str | os.PathLike, image: np.ndarray, rgb: bool = True) -> Path:
    """Encode an image with OpenCV (format from the suffix) and write it atomically.

    ``rgb=True`` means a 3-channel ``image`` is in RGB order (converted to
    OpenCV's BGR before encoding). Float32 TIFFs are written as-is.
    """
    import cv2

    path = Path(path)
    img = image
    if rgb and img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(path.suffix, img)
    if not ok:
        raise OSError(f"could not encode image for {path}")
    return atomic_write_bytes(path, buf.tobytes())


def write_csv(path: str | os.PathLike, rows: Iterable[Mapping[str, Any]]) -> Path:
    """Write all ``rows`` as one CSV, atomically. Columns are the union in first-seen order."""
    rows = list(rows)
    fields: list[str] = []
    for row in rows:
        for key in row:
            if key not in fields:
                fields.append(key)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def read_csv(path: str | os.PathLike) -> list[dict[str, str]]:
    """Read a CSV written by :func:`write_csv`; a missing file is an empty list.

    A file that is not UTF-8 text or not CSV (a field past the csv module's 128 KiB limit) is a
    :class:`~qfaap.errors.ConfigError` naming it (the CSVs read are a run folder's own tables).
    """
    path = Path(path)
    if not path.exists():
        return []
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            return list(csv.DictReader(fh))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path} is not UTF-8 text (byte {exc.start}): not a table qfaap wrote") from None
    except csv.Error as exc:
        raise ConfigError(f"{path} is not a readable CSV table ({exc})") from None


def read_json_object(path: str | os.PathLike, error: type[Exception] = ConfigError, hint: str = "") -> dict:
    """A JSON file's top-level object (a mapping); a file that is not UTF-8 JSON, nests past Python's stack or holds no
    object raises ``error`` in one line naming the file (``hint``: what the object should hold)."""
    import json

    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, RecursionError) as exc:
        raise error(f"{path}: not a JSON file ({(str(exc).splitlines() or [''])[0][:100]})") from None
    if not isinstance(data, dict):
        raise error(f"{path}: must hold a mapping of keys to values{f' ({hint})' if hint else ''}")
    return data


def read_npy(path: str | os.PathLike, what: str, error: type[Exception] = ConfigError) -> np.ndarray:
    """A ``.npy`` array of numbers (integers or floats) read without pickles; anything else raises ``error``
    in one line naming ``what`` and the file.

    The header is checked before any data is read: a dtype that is not a number is refused, and so is a
    shape whose bytes the file does not hold (a header of a few bytes may declare terabytes).
    """
    path = Path(path)

    def refuse(exc: BaseException):
        msg = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]
        return error(f"cannot read {what} {path}: {msg}")

    # a truncated or garbled header raises any of these from numpy's parser (tokenize's error included)
    garbled = (OSError, ValueError, EOFError, TypeError, SyntaxError, tokenize.TokenError, MemoryError)
    try:
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                np.lib.format.read_array_header_2_0
            shape, _, dtype = read_header(fh)
            held = os.fstat(fh.fileno()).st_size - fh.tell()
    except garbled as exc:
        raise refuse(exc) from None
    if dtype.kind not in "iuf":
        raise error(f"{what} {path} holds {dtype} values, not numbers")
    if int(np.prod(shape, dtype=np.float64)) * dtype.itemsize > held:
        raise error(f"{what} {path} declares a {shape} array of {dtype} but holds only {held} bytes")
    try:
        return np.load(path, allow_pickle=False)
    except garbled as exc:
        raise refuse(exc) from None


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
