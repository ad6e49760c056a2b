"""Safe checkpoints: plain dict, weights_only load, model rebuilt from the file alone, clear errors."""

import os

import pytest
import torch

from qfaap.errors import CheckpointError
from qfaap.models import create_model, list_models, load_checkpoint, save_checkpoint
from qfaap.models.checkpoint import FORMAT_VERSION, read_checkpoint


@pytest.mark.parametrize("name", list_models())
def test_round_trip_rebuilds_the_same_model(tmp_path, name):
    torch.manual_seed(0)
    kw = {"channel_size": 16} if name in ("ggcnn", "ggcnn2", "grconvnet") else {}
    m = create_model(name, in_channels=4, **kw)
    with torch.no_grad():  # BN running stats must travel too
        for mod in m.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_mean.uniform_(-0.1, 0.1)
    path = save_checkpoint(tmp_path / "m.pt", m, train_config={"lr": 1e-3}, metrics={"o_acc": 0.25})
    m2, info = load_checkpoint(path)
    assert type(m2) is type(m) and not m2.training
    assert info["model_name"] == name and info["model_kwargs"] == {"in_channels": 4, **kw}
    assert info["modality"] == "rgbd" and info["input_size"] == m.input_size
    assert info["train_config"] == {"lr": 1e-3} and info["metrics"] == {"o_acc": 0.25}
    assert "state_dict" not in info
    sd, sd2 = m.state_dict(), m2.state_dict()
    assert sd.keys() == sd2.keys() and all(torch.equal(sd[k], sd2[k]) for k in sd)


def test_file_is_plain_data_and_extra_entries_survive(tmp_path):
    m = create_model("ggcnn")
    opt = torch.optim.Adam(m.parameters())
    m(torch.rand(1, 3, 24, 24)).quality.sum().backward()
    opt.step()
    save_checkpoint(tmp_path / "c.pt", m, optimizer=opt.state_dict(), step=7, rng=torch.get_rng_state())
    data = torch.load(tmp_path / "c.pt", weights_only=True)  # must not need any allow-listing
    assert data["format_version"] == FORMAT_VERSION and data["step"] == 7
    opt2 = torch.optim.Adam(create_model("ggcnn").parameters())
    opt2.load_state_dict(data["optimizer"])
    with pytest.raises(ValueError, match="reserved"):
        save_checkpoint(tmp_path / "d.pt", m, state_dict={})


def test_bad_files_give_clear_errors(tmp_path):
    m = create_model("ggcnn")
    good = save_checkpoint(tmp_path / "good.pt", m)
    raw = good.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_checkpoint(tmp_path / "trunc.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint" * 20)
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    torch.save(m, tmp_path / "pickled.pt")  # a whole pickled module is refused, never unpickled
    with pytest.raises(CheckpointError, match="refuses"):
        load_checkpoint(tmp_path / "pickled.pt")
    torch.save({"state_dict": m.state_dict()}, tmp_path / "bare.pt")
    with pytest.raises(CheckpointError, match="format tag"):
        load_checkpoint(tmp_path / "bare.pt")
    data = read_checkpoint(good)
    data["format_version"] = FORMAT_VERSION + 1
    torch.save(data, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="version"):
        load_checkpoint(tmp_path / "future.pt")
    data = read_checkpoint(good)
    data["model_name"] = "alexnet"
    torch.save(data, tmp_path / "unknown.pt")
    with pytest.raises(CheckpointError, match="unknown model"):
        load_checkpoint(tmp_path / "unknown.pt")
    data = read_checkpoint(good)
    data["model_kwargs"] = {"in_channels": 4}
    torch.save(data, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(tmp_path / "mismatch.pt")


def test_save_is_atomic(tmp_path, monkeypatch):
    """A save that dies mid-write leaves the previous checkpoint intact and no temp file behind."""
    m = create_model("ggcnn")
    path = save_checkpoint(tmp_path / "last.pt", m, step=1)

    def boom(fd, *a):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError):
        save_checkpoint(path, m, step=2)
    monkeypatch.undo()
    assert read_checkpoint(path)["step"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]


def test_ddp_style_wrapper_is_unwrapped(tmp_path):
    m = create_model("ggcnn")
    wrapper = torch.nn.Module()
    wrapper.module = m
    m2, info = load_checkpoint(save_checkpoint(tmp_path / "w.pt", wrapper))
    assert info["model_name"] == "ggcnn"


def test_a_model_built_from_its_class_saves_a_checkpoint_that_loads(tmp_path):
    from qfaap.models.grconvnet import GRConvNet

    m = GRConvNet(4, channel_size=8)
    assert m.model_name == "grconvnet" and m.model_kwargs == {"in_channels": 4, "channel_size": 8}
    m2, info = load_checkpoint(save_checkpoint(tmp_path / "m.pt", m))
    assert info["model_kwargs"] == {"in_channels": 4, "channel_size": 8} and m2.modality == "rgbd"


def test_a_model_its_recorded_arguments_would_not_rebuild_is_refused(tmp_path):
    m = create_model("grconvnet", in_channels=3, channel_size=8)
    m.model_kwargs = {}                       # as a model made before qfaap recorded constructor arguments
    with pytest.raises(CheckpointError, match="recorded arguments rebuild other layers"):
        save_checkpoint(tmp_path / "m.pt", m)
    m.model_name = "not_a_model"
    with pytest.raises(CheckpointError, match="not a registered model"):
        save_checkpoint(tmp_path / "n.pt", m)
    assert not list(tmp_path.iterdir())
