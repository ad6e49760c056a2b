import subprocess
import sys

import pytest

from qfaap.cli import COMMANDS, main

ALL = ["train-model", "optimize-aqp", "eval", "sim-trials", "make-dataset", "prepare-cornell", "quickstart"]


def test_help_lists_every_subcommand():
    out = subprocess.run([sys.executable, "-m", "qfaap", "--help"], capture_output=True, text=True, check=True).stdout
    for name in ALL:
        assert name in out
    assert {c[0] for c in COMMANDS} >= set(ALL)


@pytest.mark.parametrize("name", ALL)
def test_each_subcommand_has_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert "usage: qfaap " + name in capsys.readouterr().out
