"""Every command takes --precision; an unknown one (fp16 on a CPU) is a one-line error before any work."""

from __future__ import annotations

import pytest

from qfaap.cli import main


def _error_line(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.fixture
def files(tmp_path):
    """Placeholder inputs: each command must refuse the precision before it reads them."""
    (tmp_path / "model.pt").write_bytes(b"not read")
    (tmp_path / "aqp.png").write_bytes(b"not read")
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "f0.png").write_bytes(b"not read")
    return tmp_path


def test_fp16_is_refused_by_every_command(files, capsys):
    ckpt, patch, out = str(files / "model.pt"), str(files / "aqp.png"), str(files / "out")
    commands = [
        ["train-model", "--root", str(files / "data"), "--out", out],
        ["optimize-aqp", "--checkpoint", ckpt, "--out", out],
        ["eval", "--checkpoint", ckpt, "--patch", patch, "--out", out, "--device", "cpu"],
        ["sim-trials", "--checkpoint", ckpt, "--patch", patch, "--out", out, "--workers", "0"],
        ["run-frames", "--checkpoint", ckpt, "--patch", patch, "--input", str(files / "frames"), "--out", out],
        ["quickstart", "--out", out],
    ]
    for argv in commands:
        line = _error_line(capsys, argv + ["--precision", "fp16"])
        assert "unknown precision 'fp16'" in line and "auto, fp32, bf16" in line, argv[0]
    assert not (files / "out").exists()   # refused before any run folder was made


def test_help_lists_the_precision_flag(capsys):
    for command in ("train-model", "optimize-aqp", "eval", "sim-trials", "run-frames", "quickstart"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert "--precision" in capsys.readouterr().out, command
