"""The trial log of a run (``trials.jsonl``): a :class:`qfaap.records.RecordLog` of one record per trial."""

from __future__ import annotations

from pathlib import Path

from ..records import RecordLog, RecordsError, json_safe, record_line

__all__ = ["TrialStore", "TrialsError", "compact_record", "json_safe", "publish_run", "record_line"]


class TrialsError(RecordsError):
    """A trial log, run folder or protocol argument is unusable."""


class TrialStore(RecordLog):
    """``trials.jsonl`` of a run: :meth:`append` one record per finished trial, :meth:`records` to read back."""

    what = "trial log"
    error = TrialsError


#: what a published log leaves out of each record: nothing a table or report reads (tests/trials/test_store.py
#: builds the report from a full and a compacted log and compares)
DROPPED_TRIAL_KEYS = ("traceback",)
DROPPED_ROBOT_KEYS = ("camera_point",)
#: contacts a published record keeps per method (tables read whether there was one, not the list)
KEPT_CONTACTS = 2


def compact_record(rec: dict) -> dict:
    """``rec`` without what no table reads: the traceback of an error, the robot grasp's camera-frame point, and
    all but the first :data:`KEPT_CONTACTS` robot-hand contacts of each method."""
    out = {k: v for k, v in rec.items() if k not in DROPPED_TRIAL_KEYS}
    methods = rec.get("methods")
    if isinstance(methods, dict):
        out["methods"] = {}
        for name, res in methods.items():
            res = dict(res)
            if isinstance(res.get("robot"), dict):
                res["robot"] = {k: v for k, v in res["robot"].items() if k not in DROPPED_ROBOT_KEYS}
            if isinstance(res.get("contacts"), list):
                res["contacts"] = res["contacts"][:KEPT_CONTACTS]
            out["methods"][name] = res
    return out


def publish_run(src: str | Path, dest: str | Path, made_by: str) -> Path:
    """Keep a finished run as evidence: ``dest/trials.jsonl.gz`` (its records compacted, in log order, gzip with
    no time stamp so the same run gives the same bytes), ``dest/run.json`` and ``dest/made_by.txt`` (the command
    that made it). Files are written atomically; returns ``dest``."""
    import gzip
    import json

    from ..fileio import atomic_write_bytes, atomic_write_text

    src, dest = Path(src), Path(dest)
    records = TrialStore(src / "trials.jsonl", repair=False).records()
    if not records:
        raise TrialsError(f"{src} holds no trials to publish")
    text = "".join(record_line(compact_record(r)) for r in records)
    atomic_write_bytes(dest / "trials.jsonl.gz", gzip.compress(text.encode("utf-8"), compresslevel=9, mtime=0))
    meta = src / "run.json"
    if meta.is_file():
        atomic_write_text(dest / "run.json", json.dumps(json.loads(meta.read_text()), indent=1) + "\n")
    atomic_write_text(dest / "made_by.txt", made_by.rstrip() + "\n")
    return dest


def read_run_json(path: Path) -> dict:
    """A run folder's ``run.json`` as a dict; a file that is no JSON object is a one-line :class:`TrialsError`."""
    import json

    try:
        meta = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        raise TrialsError(f"{path} is not valid JSON") from None
    if not isinstance(meta, dict):
        raise TrialsError(f"{path} does not hold a run description")
    return meta
