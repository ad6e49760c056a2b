"""The JSONL trial log: durable appends, torn last lines, later keys win."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from qfaap.trials.store import TrialsError, TrialStore, json_safe


def test_append_and_reload(tmp_path):
    path = tmp_path / "trials.jsonl"
    s = TrialStore(path)
    s.append({"key": "a", "x": np.float32(1.5), "v": np.arange(3), "bad": math.nan, "ok": np.bool_(True)})
    s.append({"key": "b", "x": 2})
    again = TrialStore(path)
    assert len(again) == 2 and "a" in again
    assert again.get("a") == {"key": "a", "x": 1.5, "v": [0, 1, 2], "bad": None, "ok": True}
    assert path.read_text().count("\n") == 2


def test_torn_last_line_is_dropped_and_cut(tmp_path):
    path = tmp_path / "trials.jsonl"
    s = TrialStore(path)
    s.append({"key": "a"})
    good = path.read_bytes()
    with open(path, "ab") as fh:
        fh.write(b'{"key": "b", "metho')   # killed mid-write
    s2 = TrialStore(path)
    assert [r["key"] for r in s2.records()] == ["a"]
    assert path.read_bytes() == good   # the torn bytes are gone, so the next append starts a clean line
    s2.append({"key": "b"})
    assert [json.loads(line)["key"] for line in path.read_text().splitlines()] == ["a", "b"]


def test_corrupt_middle_line_is_an_error(tmp_path):
    path = tmp_path / "trials.jsonl"
    path.write_text('{"key": "a"}\nnot json\n{"key": "b"}\n')
    with pytest.raises(TrialsError, match="line 2"):
        TrialStore(path)
    path.write_text('{"no_key": 1}\n')
    with pytest.raises(TrialsError, match="no key; not a qfaap trial log"):
        TrialStore(path)


def test_later_record_wins(tmp_path):
    s = TrialStore(tmp_path / "t.jsonl")
    s.append({"key": "a", "status": "error"})
    s.append({"key": "a", "status": "ok"})
    assert TrialStore(tmp_path / "t.jsonl").get("a")["status"] == "ok"


def test_json_safe_nested():
    assert json_safe({"a": [np.float64(math.inf), (np.int64(3),)]}) == {"a": [None, [3]]}
