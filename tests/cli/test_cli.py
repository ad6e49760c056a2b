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


def test_every_command_module_exists_and_a_missing_one_fails_to_import(monkeypatch):
    import importlib

    import qfaap.cli as cli

    for _, module, _ in COMMANDS:
        assert callable(importlib.import_module(f"qfaap.cli.{module}").register), module
    monkeypatch.setattr(cli, "COMMANDS", [*COMMANDS, ("nope", "no_such_command", "not a command")])
    with pytest.raises(ModuleNotFoundError, match="qfaap.cli.no_such_command"):
        cli.build_parser()
