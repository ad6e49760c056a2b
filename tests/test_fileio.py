"""qfaap.fileio's readers of outside files: one-line errors of the caller's type, naming the file."""

from __future__ import annotations

import pytest

from qfaap.errors import ConfigError
from qfaap.fileio import read_json_object


class MyError(Exception):
    pass


def test_read_json_object_reads_an_object_and_refuses_anything_else(tmp_path):
    p = tmp_path / "a.json"
    p.write_text('{"fx": 600, "nested": {"a": [1, 2]}}')
    assert read_json_object(p) == {"fx": 600, "nested": {"a": [1, 2]}}
    for text, says in [('{"fx": 600,', "not a JSON file"), ("[1, 2]", "must hold a mapping of keys to values (of fx)"),
                       ("[" * 100_000 + "]" * 100_000, "not a JSON file")]:
        p.write_text(text)
        with pytest.raises(MyError) as err:
            read_json_object(p, MyError, "of fx")
        msg = str(err.value)
        assert msg.startswith(f"{p}: {says}") and "\n" not in msg
    p.write_bytes(b"\xff\xfe{}")
    with pytest.raises(ConfigError, match="not a JSON file"):
        read_json_object(p)
