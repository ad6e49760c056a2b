"""``qfaap train-model`` end to end: run folder, resume after a kill, torchrun on gloo, errors."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from qfaap.cli import main
from qfaap.models.checkpoint import read_checkpoint

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    from qfaap.data.synthetic import write_toy_cornell

    return write_toy_cornell(tmp_path_factory.mktemp("toy") / "cornell", 24, size=64, seed=0)


def _args(root, out, *extra):
    return ["train-model", "--root", str(root), "--model", "ggcnn", "--input-size", "36", "--batch-size", "4",
            "--num-workers", "0", "--no-progress", "--out", str(out), *extra]


def _env():
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return env


def test_run_folder_contents_and_errors(toy_root, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_args(toy_root, out, "--epochs", "2", "--batches-per-epoch", "3", "--checkpoint-every", "2")) == 0
    assert sorted(p.name for p in out.iterdir()) == ["best.pt", "config.yaml", "last.pt", "metrics.csv"]
    import yaml

    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["model"] == "ggcnn" and cfg["epochs"] == 2 and cfg["lr"] == 1e-3
    rows = (out / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,step,train_loss") and "o_acc" in rows[0] and len(rows) == 3
    last = read_checkpoint(out / "last.pt")
    assert last["trainer"]["global_step"] == 6 and last["trainer"]["epoch"] == 2
    assert last["train_config"]["model"] == "ggcnn" and last["modality"] == "rgb" and last["input_size"] == 36
    # a finished run is not overwritten by accident
    assert main(_args(toy_root, out, "--epochs", "2")) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(_args(toy_root, tmp_path / "other", "--resume")) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(_args(toy_root, tmp_path / "x", "--model", "resnet")) == 2
    assert "known models" in capsys.readouterr().err
    assert main(_args(toy_root, tmp_path / "y", "--input-size", "40")) == 2
    assert "multiple of 12" in capsys.readouterr().err
    # resuming a finished run is a no-op that keeps its step count
    assert main(_args(toy_root, out, "--epochs", "2", "--batches-per-epoch", "3", "--resume")) == 0
    assert read_checkpoint(out / "last.pt")["trainer"]["global_step"] == 6


def _adam_steps(ckpt: dict) -> int:
    steps = {int(s["step"]) for s in ckpt["optimizer"]["state"].values()}
    assert len(steps) == 1
    return steps.pop()


@pytest.mark.slow
def test_kill_mid_epoch_then_resume_gives_the_same_number_of_steps(toy_root, tmp_path):
    epochs, bpe = 3, 24
    common = ["--epochs", str(epochs), "--batches-per-epoch", str(bpe), "--checkpoint-every", "4"]
    ref = tmp_path / "ref"
    assert main(_args(toy_root, ref, *common)) == 0
    ref_last = read_checkpoint(ref / "last.pt")
    assert ref_last["trainer"]["global_step"] == epochs * bpe == _adam_steps(ref_last)

    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "qfaap", *_args(toy_root, out, *common)]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    killed_at = None
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "last.pt").exists():
                trainer = read_checkpoint(out / "last.pt")["trainer"]
                if trainer["epoch"] == 1 and trainer["step_in_epoch"] >= 8:  # inside epoch 2
                    os.kill(proc.pid, signal.SIGKILL)
                    killed_at = trainer
                    break
            time.sleep(0.01)
    finally:
        if proc.poll() is None and killed_at is None:
            proc.kill()
        proc.communicate()
    assert killed_at is not None, "the run finished before it could be killed mid-epoch"
    assert proc.returncode == -signal.SIGKILL
    # what the killed run had written: epoch 1's metrics row, a best.pt, the config
    before = {name: (out / name).read_bytes() for name in ("metrics.csv", "config.yaml", "best.pt")}
    saved = tmp_path / "before"
    shutil.copytree(out, saved)
    assert len(before["metrics.csv"].decode().splitlines()) == 2

    resumed = subprocess.run([*cmd, "--resume"], env=_env(), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming" in resumed.stderr
    last = read_checkpoint(out / "last.pt")
    assert last["trainer"]["global_step"] == epochs * bpe == ref_last["trainer"]["global_step"]
    assert _adam_steps(last) == epochs * bpe
    assert last["trainer"]["epoch"] == epochs
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == epochs + 1
    # nothing written before the kill was lost or changed: epoch 1's row is kept verbatim
    assert rows[:2] == before["metrics.csv"].decode().splitlines()
    assert (out / "config.yaml").read_bytes() == before["config.yaml"]
    best = read_checkpoint(out / "best.pt")
    assert best["metrics"]["o_acc"] >= read_checkpoint(saved / "best.pt")["metrics"]["o_acc"]
    assert [float(r.split(",")[1]) for r in rows[1:]] == [bpe * (e + 1) for e in range(epochs)]
    assert not list(out.glob(".*.tmp"))


@pytest.mark.slow
def test_torchrun_two_processes_on_gloo(toy_root, tmp_path):
    out = tmp_path / "ddp"
    def cmd(epochs, *extra):
        return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "-m",
                "qfaap", *_args(toy_root, out, "--epochs", str(epochs), "--batches-per-epoch", "3", "--device", "cpu",
                                *extra)]

    res = subprocess.run(cmd(2), env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert sorted(p.name for p in out.iterdir()) == ["best.pt", "config.yaml", "last.pt", "metrics.csv"]
    last = read_checkpoint(out / "last.pt")
    assert last["trainer"]["global_step"] == 6 and _adam_steps(last) == 6
    assert "batch 4×2" in res.stderr  # two ranks, one log
    assert res.stderr.count("epoch 2/2:") == 1 and res.stdout.count("done:") == 1
    rows = (out / "metrics.csv").read_text().splitlines()
    header = rows[0].split(",")
    val_images = int(float(rows[1].split(",")[header.index("val_images")]))
    assert val_images == 3  # 10 % of 24 images: both ranks' shares reduced into one count
    torch.load(out / "last.pt", weights_only=True)
    # resuming under torchrun continues the same run (here: one more epoch)
    res = subprocess.run(cmd(3, "--resume"), env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    last = read_checkpoint(out / "last.pt")
    assert last["trainer"]["global_step"] == 9 and _adam_steps(last) == 9
    assert len((out / "metrics.csv").read_text().splitlines()) == 4


# --------------------------------------------------------------------------- --mix


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory):
    """12 toy scenes in the OCID layout (the simulator's): 10 train / 2 held out."""
    from helpers import write_toy_ocid

    return write_toy_ocid(tmp_path_factory.mktemp("sim") / "ocid", 12, size=72, seed=4)


def _mix_args(sim_root, out, *extra):
    return _args(sim_root, out, "--dataset", "ocid", "--epochs", "1", "--batches-per-epoch", "1", *extra)


def test_a_mixed_run_trains_records_its_mix_and_resumes_only_with_it(sim_root, toy_root, tmp_path, capsys):
    import yaml

    out, spec = tmp_path / "mixed", f"cornell:{toy_root}:2"
    assert main(_mix_args(sim_root, out, "--mix", spec)) == 0
    err = capsys.readouterr().err
    # 24 Cornell scenes: 21 train (3 held out), twice per pass; 12 OCID scenes: 10 train, 2 held out
    assert "on ocid + mix: 52 train / 2 held-out images" in err
    assert f"ocid {sim_root}: 10; cornell {toy_root}: 21 × 2 = 42 (52 in all)" in err
    assert yaml.safe_load((out / "config.yaml").read_text())["mix"] == [spec]
    last = read_checkpoint(out / "last.pt")
    assert last["train_config"]["mix"] == [spec] and last["trainer"]["global_step"] == 1
    header, row = (out / "metrics.csv").read_text().splitlines()
    assert float(row.split(",")[header.split(",").index("val_images")]) == 2  # OCID's held-out images only
    # the same sources spelt otherwise resume (a finished run: a no-op); another mix or none is refused
    assert main(_mix_args(sim_root, out, "--mix", f"cornell:{toy_root}/:2", "--resume")) == 0
    capsys.readouterr()
    for other in (["--mix", f"cornell:{toy_root}:3"], ["--mix", spec, spec], []):
        assert main(_mix_args(sim_root, out, *other, "--resume")) == 2
        err = capsys.readouterr().err.strip()
        assert "resume with the same --mix" in err and "\n" not in err, err
    assert read_checkpoint(out / "last.pt")["trainer"]["global_step"] == 1


@pytest.mark.parametrize("spec, why", [
    ("kitti:{toy}", "unknown dataset 'kitti'"),
    ("cornell", "expected DATASET:ROOT"),
    ("cornell:", "no ROOT"),
    ("cornell:{toy}:0", "positive integer, got '0'"),
    ("cornell:{toy}:-3", "positive integer, got '-3'"),
    ("cornell:{toy}:1.5", "positive integer, got '1.5'"),
    ("cornell:{toy}/missing:2", "root folder not found"),
    ("ocid:{toy}", "no ocid samples found"),          # a folder of another dataset's format
])
def test_a_bad_mix_spec_is_a_one_line_error_naming_it(sim_root, toy_root, tmp_path, capsys, spec, why):
    spec = spec.format(toy=toy_root)
    out = tmp_path / "bad"
    assert main(_mix_args(sim_root, out, "--mix", f"cornell:{toy_root}", spec)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: mix spec {spec!r}: ") and why in err and "\n" not in err, err
    assert not out.exists()  # refused before the run folder is made
