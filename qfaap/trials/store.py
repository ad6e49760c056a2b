"""The trial log of a run (``trials.jsonl``): a :class:`qfaap.records.RecordLog` of one record per trial."""

from __future__ import annotations

from ..records import RecordLog, RecordsError, json_safe, record_line

__all__ = ["TrialStore", "TrialsError", "json_safe", "record_line"]


class TrialsError(RecordsError):
    """A trial log, run folder or protocol argument is unusable."""


class TrialStore(RecordLog):
    """``trials.jsonl`` of a run: :meth:`append` one record per finished trial, :meth:`records` to read back."""

    what = "trial log"
    error = TrialsError
