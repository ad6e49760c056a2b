"""The training library: sampler, RNG state, and learning on the toy Cornell scenes."""

import random

import numpy as np
import pytest
import torch

from qfaap.training.config import TrainConfig, validate_config
from qfaap.training.loop import ResumableDistributedSampler, rng_state, set_rng_state


def test_sampler_is_deterministic_and_resumes_mid_epoch():
    s = ResumableDistributedSampler(10, batch_size=3, steps=7, seed=5)
    s.set_epoch(2)
    full = list(s)
    assert len(full) == len(s) == 21
    # more steps than one pass: successive permutations, each a full pass over the data
    assert sorted(full[:10]) == list(range(10)) and sorted(full[10:20]) == list(range(10))
    s.set_epoch(2, start_step=4)
    assert list(s) == full[12:] and len(s) == 9
    s.set_epoch(3)
    assert list(s) != full
    again = ResumableDistributedSampler(10, batch_size=3, steps=7, seed=5)
    again.set_epoch(2)
    assert list(again) == full
    s.set_epoch(2, start_step=7)
    assert list(s) == []
    with pytest.raises(ValueError):
        s.set_epoch(2, start_step=8)


def test_sampler_splits_each_global_batch_across_ranks():
    ranks = [ResumableDistributedSampler(11, batch_size=2, steps=4, seed=1, rank=r, world_size=3) for r in range(3)]
    for r in ranks:
        r.set_epoch(0, start_step=1)
    parts = [list(r) for r in ranks]
    assert all(len(p) == 6 for p in parts)
    order = ranks[0].global_order().view(4, 3, 2)
    for step in range(3):
        got = [parts[r][2 * step:2 * step + 2] for r in range(3)]
        assert sum(got, []) == order[step + 1].reshape(-1).tolist()


def test_rng_state_round_trip_is_plain_data(tmp_path):
    state = rng_state()
    torch.save(state, tmp_path / "rng.pt")
    loaded = torch.load(tmp_path / "rng.pt", weights_only=True)
    a = (torch.rand(3), np.random.rand(3), random.random())
    set_rng_state(loaded)
    b = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]


def test_config_validation_names_the_problem():
    from qfaap.errors import ConfigError

    with pytest.raises(ConfigError, match="root"):
        validate_config(TrainConfig())
    with pytest.raises(ConfigError, match="known models"):
        validate_config(TrainConfig(root=".", model="vgg"))
    with pytest.raises(ConfigError, match="batch_size"):
        validate_config(TrainConfig(root=".", batch_size=0))


def test_paper_defaults():
    cfg = TrainConfig()
    assert (cfg.lr, cfg.batch_size, cfg.epochs, cfg.split_mode, cfg.split_ratio) == (1e-3, 8, 50, "image", 0.9)
    from qfaap.training.config import resolved_augment

    assert resolved_augment(TrainConfig(dataset="cornell")) and resolved_augment(TrainConfig(dataset="ocid"))
    assert not resolved_augment(TrainConfig(dataset="jacquard"))
    assert resolved_augment(TrainConfig(dataset="jacquard", augment=True))


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    from qfaap.data.synthetic import write_toy_cornell

    return write_toy_cornell(tmp_path_factory.mktemp("toy") / "cornell", 80, size=64, seed=3)


@pytest.mark.slow
@pytest.mark.parametrize("model, extra, steps", [
    ("ggcnn", [], 200),
    ("grconvnet", ["--channel-size", "8"], 400),
])
def test_train_model_learns_on_toy_scenes(toy_root, tmp_path, model, extra, steps):
    """A few hundred CPU steps of train-model lift held-out O-ACC well above the untrained model's."""
    from torch.utils.data import DataLoader

    from qfaap.cli import main
    from qfaap.data import build_dataset, collate_grasp_batch
    from qfaap.models import create_model, load_checkpoint
    from qfaap.training.loop import evaluate

    out = tmp_path / "run"
    epochs = 4
    args = ["train-model", "--dataset", "cornell", "--root", str(toy_root), "--model", model, *extra,
            "--input-size", "48", "--epochs", str(epochs), "--batches-per-epoch", str(steps // epochs),
            "--split-ratio", "0.75", "--no-augment", "--num-workers", "0", "--no-progress", "--seed", "1",
            "--out", str(out)]
    assert main(args) == 0
    val = build_dataset("cornell", toy_root, split="val", modality="rgb", input_size=48, augment=False,
                        split_ratio=0.75)
    assert len(val) == 20
    loader = DataLoader(val, batch_size=8, collate_fn=collate_grasp_batch)
    torch.manual_seed(1)
    untrained = evaluate(create_model(model, channel_size=8 if extra else None, input_size=48), loader,
                         torch.device("cpu"))["o_acc"]
    trained_model, info = load_checkpoint(out / "best.pt")
    trained = evaluate(trained_model, loader, torch.device("cpu"))["o_acc"]
    assert info["metrics"]["o_acc"] == pytest.approx(trained)
    assert info["trainer"]["global_step"] <= steps
    assert trained >= 0.5 and trained >= untrained + 0.3, (untrained, trained)


def test_every_paper_config_exists_and_loads():
    from pathlib import Path

    from qfaap.config import load_config
    from qfaap.models import create_model, list_models

    folder = Path(__file__).resolve().parents[1] / "configs" / "train"
    for model in list_models():
        for dataset in ("cornell", "jacquard", "ocid"):
            cfg = load_config(TrainConfig, folder / f"{model}_{dataset}.yaml", {"root": "."})
            validate_config(cfg)
            assert (cfg.model, cfg.dataset, cfg.lr, cfg.batch_size, cfg.epochs) == (model, dataset, 1e-3, 8, 50)
            assert cfg.input_size == create_model(model).input_size
            assert cfg.augment is (dataset != "jacquard")
    small = load_config(TrainConfig, folder / "cpu_small.yaml", {"root": "."})
    validate_config(small)
    assert small.device == "cpu" and small.batches_per_epoch


def test_init_starts_from_a_checkpoint(toy_root, tmp_path, capsys):
    from qfaap.cli import main
    from qfaap.models import create_model, load_checkpoint, save_checkpoint

    torch.manual_seed(7)
    start = create_model("ggcnn", input_size=48, channel_size=8)
    save_checkpoint(tmp_path / "start.pt", start)
    args = ["train-model", "--dataset", "cornell", "--root", str(toy_root), "--model", "ggcnn", "--channel-size",
            "8", "--input-size", "48", "--epochs", "1", "--batches-per-epoch", "1", "--lr", "1e-12",
            "--no-augment", "--num-workers", "0", "--no-progress", "--max-eval-samples", "4"]
    assert main(args + ["--init", str(tmp_path / "start.pt"), "--out", str(tmp_path / "ft")]) == 0
    assert main(args + ["--out", str(tmp_path / "fresh")]) == 0
    tuned, _ = load_checkpoint(tmp_path / "ft" / "last.pt")
    fresh, _ = load_checkpoint(tmp_path / "fresh" / "last.pt")
    for (name, a), b, c in zip(start.state_dict().items(), tuned.state_dict().values(), fresh.state_dict().values()):
        torch.testing.assert_close(b, a, atol=1e-8, rtol=0, msg=name)    # one step at lr 1e-12 moves nothing
    assert any(not torch.allclose(a, c) for a, c in zip(start.state_dict().values(), fresh.state_dict().values()))
    capsys.readouterr()
    save_checkpoint(tmp_path / "narrow.pt", create_model("ggcnn", input_size=48, channel_size=4))
    assert main(args + ["--init", str(tmp_path / "narrow.pt"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --init") and "do not fit" in err and "\n" not in err
    save_checkpoint(tmp_path / "gr.pt", create_model("grconvnet", input_size=48, channel_size=8))
    assert main(args + ["--init", str(tmp_path / "gr.pt"), "--out", str(tmp_path / "y")]) == 2
    assert "holds grconvnet" in capsys.readouterr().err


def test_epoch_lr_steps_down_after_each_milestone():
    from qfaap.errors import ConfigError
    from qfaap.training.config import epoch_lr

    cfg = TrainConfig(root=".", lr=1e-3, lr_milestones=[2, 4], lr_gamma=0.5)
    assert [epoch_lr(cfg, e) for e in range(6)] == pytest.approx([1e-3, 1e-3, 5e-4, 5e-4, 2.5e-4, 2.5e-4])
    assert epoch_lr(TrainConfig(root="."), 30) == 1e-3  # no milestones: the paper's fixed rate
    for bad in ([3, 2], [0], [2, 2]):
        with pytest.raises(ConfigError, match="lr_milestones"):
            validate_config(TrainConfig(root=".", lr_milestones=bad))
    with pytest.raises(ConfigError, match="lr_gamma"):
        validate_config(TrainConfig(root=".", lr_gamma=0.0))


def test_lr_milestones_apply_per_epoch_and_on_resume(toy_root, tmp_path):
    """The schedule lowers the logged (and used) rate, and a run resumed with milestones added gets the rate its
    epoch number says, as the GR-ConvNet default was (a fixed rate for 11 epochs, then --lr-milestones 11)."""
    import csv

    from qfaap.cli import main

    args = ["train-model", "--dataset", "cornell", "--root", str(toy_root), "--model", "ggcnn", "--channel-size",
            "8", "--input-size", "48", "--batches-per-epoch", "1", "--no-augment", "--num-workers", "0",
            "--no-progress", "--max-eval-samples", "4", "--lr", "1e-3"]

    def lrs(run):
        with open(run / "metrics.csv") as f:
            return [float(r["lr"]) for r in csv.DictReader(f)]

    assert main(args + ["--epochs", "3", "--lr-milestones", "1", "2", "--lr-gamma", "0.5",
                        "--out", str(tmp_path / "a")]) == 0
    assert lrs(tmp_path / "a") == pytest.approx([1e-3, 5e-4, 2.5e-4])
    assert main(args + ["--epochs", "2", "--out", str(tmp_path / "b")]) == 0
    assert main(args + ["--epochs", "3", "--lr-milestones", "2", "--resume", "--out", str(tmp_path / "b")]) == 0
    assert lrs(tmp_path / "b") == pytest.approx([1e-3, 1e-3, 1e-4])


def test_an_rgb_checkpoint_starts_an_rgbd_height_model(toy_root, tmp_path, capsys):
    """--init widens an rgb model to rgbd: the depth filters start at zero, so the first output is the rgb one."""
    from qfaap.cli import main
    from qfaap.models import create_model, load_checkpoint, save_checkpoint
    from qfaap.models.checkpoint import widened_to_depth

    torch.manual_seed(3)
    rgb_model = create_model("grconvnet", input_size=48, channel_size=8).eval()
    save_checkpoint(tmp_path / "rgb.pt", rgb_model)
    args = ["train-model", "--dataset", "cornell", "--root", str(toy_root), "--model", "grconvnet",
            "--channel-size", "8", "--input-size", "48", "--epochs", "1", "--batches-per-epoch", "1",
            "--lr", "1e-12", "--no-augment", "--num-workers", "0", "--no-progress", "--max-eval-samples", "4",
            "--modality", "rgbd", "--depth-kind", "height"]
    assert main(args + ["--init", str(tmp_path / "rgb.pt"), "--out", str(tmp_path / "wide")]) == 0
    wide, info = load_checkpoint(tmp_path / "wide" / "last.pt")
    assert (wide.modality, wide.depth_kind, info["depth_kind"]) == ("rgbd", "height", "height")
    widened = 0
    for (name, w), v in zip(wide.state_dict().items(), rgb_model.state_dict().values()):
        if "running" in name or "num_batches" in name:
            continue    # the one training step moved the batch-norm statistics
        if w.shape != v.shape:
            widened += 1
            assert torch.count_nonzero(w[:, 0].abs() > 1e-8) == 0, name   # depth (first) filters start at 0
            w = w[:, 1:]
        torch.testing.assert_close(w, v, atol=1e-8, rtol=0, msg=name)
    assert widened == 1
    # with the rgb model's statistics too, the widened model computes what the rgb model did, whatever the depth
    fresh = create_model("grconvnet", modality="rgbd", input_size=48, channel_size=8, depth_kind="height").eval()
    fresh.load_state_dict(widened_to_depth(rgb_model.state_dict(), fresh.state_dict()))
    rgb = torch.rand(2, 3, 48, 48)
    depth = 0.7 + 0.05 * torch.rand(2, 1, 48, 48)
    torch.testing.assert_close(fresh(rgb, depth).stack(), rgb_model(rgb).stack(), atol=1e-5, rtol=0)
    # a depth model of another kind may not start it, and neither may the rgbd model read the stored depth
    capsys.readouterr()
    assert main(args[:-2] + ["--init", str(tmp_path / "wide" / "last.pt"), "--out", str(tmp_path / "x")]) == 2
    assert "reads depth_kind 'height', but the config trains 'distance'" in capsys.readouterr().err
    assert main(args[:-4] + ["--depth-kind", "height", "--out", str(tmp_path / "y")]) == 2
    assert "needs a modality that reads depth" in capsys.readouterr().err
