"""The library entry points a notebook uses: ``qfaap.aqp.optimize_aqp`` and ``qfaap.evaluate.evaluate``.

Each returns its results as data and writes nothing unless asked; the same
settings through the command line give the same numbers and files.
"""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest
import torch

from qfaap.aqp import AQPConfig, load_patch, optimize_aqp, save_patch
from qfaap.cli import main
from qfaap.errors import ConfigError
from qfaap.evaluate import EvalConfig, evaluate

pytestmark = pytest.mark.slow

S = 48
AQP_FLAGS = dict(dataset="cornell", epochs=2, batch_size=4, batches_per_epoch=2, val_limit=4, val_batch_size=4,
                 device="cpu", lr_milestones=[1])
EVAL_FLAGS = dict(dataset="cornell", split="all", limit=4, batch_size=2, device="cpu", overlays=1,
                  pqgd_iters=[1, 2], progress=False)


def _flags(d: dict) -> list[str]:
    out = []
    for k, v in d.items():
        flag = "--" + k.replace("_", "-")
        if isinstance(v, bool):
            out.append(flag if v else "--no-" + k.replace("_", "-"))
        else:
            out += [flag, *map(str, v if isinstance(v, list) else [v])]
    return out


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from qfaap.data.synthetic import write_toy_cornell
    from qfaap.models import create_model
    from qfaap.models.checkpoint import save_checkpoint

    base = tmp_path_factory.mktemp("api")
    root = write_toy_cornell(base / "toy", 24, size=64, seed=3)
    torch.manual_seed(0)
    ckpt = save_checkpoint(base / "ggcnn.pt", create_model("ggcnn", 3, channel_size=8, input_size=S))
    return base, root, ckpt


def test_optimize_aqp_returns_what_the_command_writes(world, tmp_path, monkeypatch):
    base, root, ckpt = world
    monkeypatch.chdir(tmp_path)   # a default run folder would appear here
    lines, seen = [], []
    result = optimize_aqp(checkpoint=ckpt, root=root, **AQP_FLAGS, save=False, progress=lines.append,
                          on_epoch=seen.append)
    assert list(tmp_path.iterdir()) == []          # save=False writes nothing
    assert result.run_dir is None
    assert [r["epoch"] for r in result.epochs] == [1, 2] and seen == result.epochs
    assert lines[0].startswith("optimising a 48px AQP") and "no run folder" in lines[0]
    assert any(line.startswith("epoch 2/2") for line in lines) and lines[-1].startswith("best q_acc")
    assert result.patch.shape == (3, S, S) and 0 <= float(result.patch.min()) <= float(result.patch.max()) <= 1
    assert result.config.precision == "fp32" and result.config.checkpoint == str(ckpt)
    best = max(result.epochs, key=lambda r: r["q_acc"])    # ties: the first epoch keeps it
    assert result.best_epoch == best["epoch"] and result.best_value == best["q_acc"]

    # the command with the same settings: the same patches and the same metrics, in files
    run = base / "aqp-cli"
    assert main(["optimize-aqp", "--checkpoint", str(ckpt), "--root", str(root), "--out", str(run),
                 *_flags(AQP_FLAGS)]) == 0
    assert torch.equal(load_patch(run / "aqp_last.pt"), result.last_patch)
    assert torch.equal(load_patch(run / "aqp_best.pt"), result.patch)
    rows = _csv(run / "metrics.csv")
    assert [float(r["q_acc"]) for r in rows] == [r["q_acc"] for r in result.epochs]
    assert [float(r["loss"]) for r in rows] == pytest.approx([r["loss"] for r in result.epochs], rel=1e-12)

    # a config object and keyword overrides combine; the object is left as it was
    cfg = AQPConfig(checkpoint=str(ckpt), root=str(root), **AQP_FLAGS)
    saved = optimize_aqp(cfg, epochs=1, out=str(base / "aqp-lib"), progress=None)
    assert saved.run_dir == base / "aqp-lib" and (saved.run_dir / "aqp_best.png").is_file()
    assert [r["q_acc"] for r in saved.epochs] == [result.epochs[0]["q_acc"]]
    assert cfg.epochs == 2 and cfg.precision == "auto"
    with pytest.raises(ConfigError, match="unknown key.*epoch_count"):
        optimize_aqp(cfg, epoch_count=3, save=False)
    with pytest.raises(ConfigError, match="save=False"):
        optimize_aqp(cfg, out=str(tmp_path / "x"), save=False)


def test_evaluate_returns_the_tables_and_writes_only_when_asked(world, tmp_path, monkeypatch):
    base, root, ckpt = world
    monkeypatch.chdir(tmp_path)
    patch = torch.rand(3, S, S, generator=torch.Generator().manual_seed(1))
    result = evaluate(checkpoint=ckpt, patch=patch, root=root, **EVAL_FLAGS)
    assert list(tmp_path.iterdir()) == []          # scoring writes nothing
    assert [r["method"] for r in result.rows] == ["original", "noise", "noise&PQGD (N=1)", "AQP",
                                                  "AQP&PQGD (N=1)", "AQP&PQGD (N=2)"]
    assert [r["pqgd_iters"] for r in result.table7] == [1, 2]
    assert result.table7[1]["q_acc"] == result.row("AQP&PQGD (N=2)")["q_acc"]
    for r in result.rows:
        assert 0 <= r["q_acc"] <= 1 and r["images"] == 4 and r["o_acc"] == result.rows[0]["o_acc"]
    assert "patch tensor (48, 48)" in result.protocol and "| AQP&PQGD (N=2)" in result.markdown()
    with pytest.raises(KeyError, match="no row 'AQP&PQGD'"):
        result.row("AQP&PQGD")

    # the same patch from a file, through the command: the same table, and the files hold the rows
    save_patch(base / "rand", patch)
    out = base / "ev-cli"
    assert main(["eval", "--checkpoint", str(ckpt), "--patch", str(base / "rand.pt"), "--root", str(root),
                 "--out", str(out), *_flags(EVAL_FLAGS)]) == 0
    cli_rows = _csv(out / "results.csv")
    assert [r["method"] for r in cli_rows] == [r["method"] for r in result.rows]
    for a, b in zip(cli_rows, result.rows):
        assert (float(a["q_acc"]), float(a["q_acc_raw"]), float(a["o_acc"])) == (b["q_acc"], b["q_acc_raw"],
                                                                                 b["o_acc"])

    # write() makes the run folder; a tensor patch is kept there and config.yaml names it
    run = result.write(tmp_path / "ev")
    assert [float(r["q_acc"]) for r in _csv(run / "results.csv")] == [r["q_acc"] for r in result.rows]
    assert (run / "results.md").read_text().startswith(result.protocol)
    assert (run / "overlays.png").is_file() and (run / "heatmap_iters.png").is_file()
    from qfaap.config import load_config

    recorded = load_config(EvalConfig, run / "config.yaml")
    assert torch.equal(load_patch(recorded.patch), patch)
    assert recorded.precision == "fp32" and recorded.split_mode == "image"


def test_library_imports_need_no_command_line_and_no_import_order():
    for code in ("from qfaap.aqp import optimize_aqp, AQPConfig, AQPResult",
                 "import qfaap.attack.optimize; from qfaap.aqp import optimize_aqp",
                 "from qfaap.evaluate import evaluate, EvalConfig, EvalResult; import qfaap.aqp",
                 "import qfaap.attack.scoring, qfaap.evaluate, qfaap.attack.optimize"):
        probe = f"{code}\nimport sys\nassert not any(m.startswith('qfaap.cli') for m in sys.modules), sorted(sys.modules)"
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
        assert done.returncode == 0, (code, done.stderr[-2000:])
