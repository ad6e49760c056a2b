"""``qfaap sim-trials``: one-line errors, a killed run completed by --resume, SIGTERM stopping its workers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from qfaap.cli import main
from helpers import write_tiny_assets

pytest.importorskip("pybullet")


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    return write_tiny_assets(tmp_path_factory.mktemp("cli_assets"), input_size=228)


def _error_line(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_bad_inputs_give_one_line(assets, tmp_path, capsys):
    model, patch = assets
    base = ["sim-trials", "--out", str(tmp_path / "r"), "--workers", "0"]
    assert "checkpoint not found" in _error_line(capsys, base + ["--checkpoint", str(tmp_path / "no.pt"),
                                                                  "--patch", str(patch)])
    assert "patch not found" in _error_line(capsys, base + ["--checkpoint", str(model), "--patch",
                                                             str(tmp_path / "no.png")])
    assert "need --patch" in _error_line(capsys, base + ["--checkpoint", str(model)])
    assert "unknown method 'qfap'" in _error_line(capsys, base + ["--checkpoint", str(model), "--patch",
                                                                  str(patch), "--methods", "qfap"])
    assert "unknown protocol 'nd'" in _error_line(capsys, base + ["--checkpoint", str(model), "--patch", str(patch),
                                                                  "--protocol", "nd"])
    assert "ONNX hand-segmentation model not found" in _error_line(
        capsys, base + ["--checkpoint", str(model), "--patch", str(patch), "--segmenter", "onnx", "--onnx-model",
                        str(tmp_path / "hand.onnx")])
    bad_ckpt = tmp_path / "bad.pt"
    bad_ckpt.write_bytes(b"not a checkpoint")
    assert "bad.pt" in _error_line(capsys, base + ["--checkpoint", str(bad_ckpt), "--patch", str(patch)])
    assert "--resume needs --out" in _error_line(capsys, ["sim-trials", "--checkpoint", str(model), "--patch",
                                                          str(patch), "--resume"])
    ok = base + ["--checkpoint", str(model), "--patch", str(patch)]
    assert "clearance_mm must be >= 0" in _error_line(capsys, ok + ["--clearance-mm", "-1"])
    assert "candidates must be an integer >= 1" in _error_line(capsys, ok + ["--candidates", "0"])
    assert "--pair-gap-cm must be within 0-12 cm" in _error_line(capsys, ok + ["--pair-gap-cm=-2"])
    assert "--pair-gap-cm 'wide' must be a number" in _error_line(capsys, ok + ["--pair-gap-cm", "wide"])


@pytest.mark.slow
def test_killed_run_resumes_without_repeating_or_losing(assets, tmp_path, capsys):
    model, patch = assets
    out = tmp_path / "run"
    argv = ["sim-trials", "--protocol", "nd-acc", "--checkpoint", str(model), "--patch", str(patch),
            "--methods", "original", "qfaap", "--pairs", "1", "--trials", "4", "--pqgd-iters", "1",
            "--min-quality=-1e9", "--out", str(out)]
    log = out / "trials.jsonl"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "qfaap", *argv, "--workers", "1"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and log.read_text().count("\n") >= 1:
                break
            time.sleep(0.2)
    finally:
        early_exit = proc.poll()
        if early_exit is None:
            os.killpg(proc.pid, signal.SIGKILL)   # the whole run: CLI and its worker, mid-trial
        proc.wait()
    assert early_exit is None, f"the run ended by itself (exit {early_exit}) before it could be killed"
    lines_before = log.read_text().splitlines()
    assert 1 <= len(lines_before) < 4
    assert main(argv + ["--workers", "0", "--resume"]) == 0
    printed = capsys.readouterr().out
    assert "ND-ACC" in printed and "McNemar p" in printed
    # the printed report is the one written into the run folder, over all four trials
    report = json.loads((out / "report" / "report.json").read_text())
    assert [(e["method"], e["n"]) for e in report["rates"]] == [("original", 4), ("qfaap", 4)]
    assert (out / "report" / "report.md").read_text().count("Original ND-ACC") == 1
    lines = log.read_text().splitlines()
    assert lines[:len(lines_before)] == lines_before
    keys = [json.loads(x)["key"] for x in lines]
    assert sorted(keys) == [f"nd-acc/0/{t}" for t in range(4)]   # each trial exactly once
    table = (out / "table.csv").read_text().splitlines()
    assert table[1].startswith("Original ND-ACC,") and table[1].split(",")[1].endswith("/4")


def _trial_workers(pid: int) -> set[int]:
    """The spawn workers among ``pid``'s children (not multiprocessing's resource tracker)."""
    kids: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids.update(int(x) for x in (task / "children").read_text().split())
    return {k for k in kids if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()}


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads child processes from Linux /proc")
def test_sigterm_stops_the_workers_and_keeps_finished_trials(assets, tmp_path):
    model, patch = assets
    out = tmp_path / "run"
    argv = ["sim-trials", "--protocol", "nd-acc", "--checkpoint", str(model), "--patch", str(patch),
            "--methods", "original", "--pairs", "1", "--trials", "8", "--pqgd-iters", "1",
            "--min-quality=-1e9", "--workers", "2", "--threads", "1", "--out", str(out)]
    log = out / "trials.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "qfaap", *argv], env=dict(os.environ, OMP_NUM_THREADS="1"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and log.read_text().count("\n") >= 1:
                workers = _trial_workers(proc.pid)
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the run ended by itself before it could be stopped"
        assert len(workers) == 2, workers
        proc.send_signal(signal.SIGTERM)          # the CLI alone, as a job scheduler or `kill` would
        _, err = proc.communicate(timeout=60)
        # checked the moment the CLI is gone: it must have stopped its workers itself. Without that, they
        # went on with their trial (minutes on a real model) and only died when writing to the closed pipe.
        left = [w for w in workers if _alive(w)]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived the CLI"
    assert proc.returncode == 143 and "terminated" in err.decode()
    lines = log.read_text().splitlines()
    assert 1 <= len(lines) < 8 and all(json.loads(x)["status"] for x in lines)   # whole records only


@pytest.mark.parametrize("name", ["nd-acc", "ch-rate"])
def test_shipped_configs_load(name):
    from qfaap.config import load_config
    from qfaap.trials.config import SimTrialsConfig

    root = Path(__file__).resolve().parents[2]
    cfg = load_config(SimTrialsConfig, root / "configs" / "sim" / f"{name}.yaml")
    assert cfg.protocol == name and cfg.trials == 10 and cfg.pqgd_iters == 5
    assert "qfaap" in cfg.methods and "noise-sz" in cfg.methods
