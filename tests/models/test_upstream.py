"""``qfaap import-weights``: published whole-model pickles and state dicts, read without running them.

The fixtures are written here in the upstream layouts: stand-in classes under the upstream module paths
(``inference.models.grconvnet3``, ``models.ggcnn``, ``models.ggcnn2``) with the upstream layer names, saved
with ``torch.save`` in both of torch's file formats, then removed from ``sys.modules`` before the conversion.
"""

from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from qfaap.cli import main
from qfaap.errors import CheckpointError
from qfaap.models import load_checkpoint
from qfaap.models.torchfile import read_torch_file
from qfaap.models.upstream import convert, import_weights, read_upstream

pytestmark = pytest.mark.filterwarnings("ignore:Couldn.t retrieve source code")

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real-samples"
UPSTREAM_GRCONVNET = REAL / "upstream-grconvnet" / "epoch_30_iou_0.97"
CORNELL_10 = REAL / "cornell-10"


class _Heads(nn.Module):
    """The four upstream head convolutions (pos, cos, sin, width) on one feature map."""

    def heads(self, x):
        return (self.pos_output(x), self.cos_output(x), self.sin_output(x), self.width_output(x))


class ResidualBlock(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.conv1, self.bn1 = nn.Conv2d(c, c, 3, padding=1), nn.BatchNorm2d(c)
        self.conv2, self.bn2 = nn.Conv2d(c, c, 3, padding=1), nn.BatchNorm2d(c)

    def forward(self, x):
        return x + self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x)))))


class GenerativeResnet(_Heads):
    """GR-ConvNet as the upstream file lays it out (conv1..conv6, res1..res5, *_output, dropout_*)."""

    def __init__(self, cin=4, c=8, prob=0.1):
        super().__init__()
        self.conv1, self.bn1 = nn.Conv2d(cin, c, 9, 1, 4), nn.BatchNorm2d(c)
        self.conv2, self.bn2 = nn.Conv2d(c, 2 * c, 4, 2, 1), nn.BatchNorm2d(2 * c)
        self.conv3, self.bn3 = nn.Conv2d(2 * c, 4 * c, 4, 2, 1), nn.BatchNorm2d(4 * c)
        for i in range(1, 6):
            setattr(self, f"res{i}", ResidualBlock(4 * c))
        self.conv4 = nn.ConvTranspose2d(4 * c, 2 * c, 4, 2, 1, output_padding=1)
        self.bn4 = nn.BatchNorm2d(2 * c)
        self.conv5 = nn.ConvTranspose2d(2 * c, c, 4, 2, 2, output_padding=1)
        self.bn5 = nn.BatchNorm2d(c)
        self.conv6 = nn.ConvTranspose2d(c, c, 9, 1, 4)
        for h in ("pos", "cos", "sin", "width"):
            setattr(self, f"{h}_output", nn.Conv2d(c, 1, 2))
        self.dropout = prob > 0
        for h in ("pos", "cos", "sin", "wid"):
            setattr(self, f"dropout_{h}", nn.Dropout(p=prob))

    def forward(self, x):
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = F.relu(self.bn3(self.conv3(x)))
        for i in range(1, 6):
            x = getattr(self, f"res{i}")(x)
        x = F.relu(self.bn4(self.conv4(x)))
        x = self.conv6(F.relu(self.bn5(self.conv5(x))))
        return self.heads(x)


class GGCNN(_Heads):
    def __init__(self, cin=1):
        super().__init__()
        f = [32, 16, 8, 8, 16, 32]
        self.conv1 = nn.Conv2d(cin, f[0], 9, stride=3, padding=3)
        self.conv2 = nn.Conv2d(f[0], f[1], 5, stride=2, padding=2)
        self.conv3 = nn.Conv2d(f[1], f[2], 3, stride=2, padding=1)
        self.convt1 = nn.ConvTranspose2d(f[2], f[3], 3, stride=2, padding=1, output_padding=1)
        self.convt2 = nn.ConvTranspose2d(f[3], f[4], 5, stride=2, padding=2, output_padding=1)
        self.convt3 = nn.ConvTranspose2d(f[4], f[5], 9, stride=3, padding=3, output_padding=1)
        for h in ("pos", "cos", "sin", "width"):
            setattr(self, f"{h}_output", nn.Conv2d(f[5], 1, 2))

    def forward(self, x):
        for name in ("conv1", "conv2", "conv3", "convt1", "convt2", "convt3"):
            x = F.relu(getattr(self, name)(x))
        return self.heads(x)


class GGCNN2(_Heads):
    def __init__(self, cin=1):
        super().__init__()
        f = [16, 16, 32, 16]
        relu = lambda: nn.ReLU(inplace=True)  # noqa: E731
        self.features = nn.Sequential(
            nn.Conv2d(cin, f[0], 11, padding=5), relu(), nn.Conv2d(f[0], f[0], 5, padding=2), relu(),
            nn.MaxPool2d(2, 2),
            nn.Conv2d(f[0], f[1], 5, padding=2), relu(), nn.Conv2d(f[1], f[1], 5, padding=2), relu(),
            nn.MaxPool2d(2, 2),
            nn.Conv2d(f[1], f[2], 5, dilation=2, padding=4), relu(), nn.Conv2d(f[2], f[2], 5, dilation=4, padding=8),
            relu(),
            nn.UpsamplingBilinear2d(scale_factor=2), nn.Conv2d(f[2], f[3], 3, padding=1), relu(),
            nn.UpsamplingBilinear2d(scale_factor=2), nn.Conv2d(f[3], f[3], 3, padding=1), relu())
        for h in ("pos", "cos", "sin", "width"):
            setattr(self, f"{h}_output", nn.Conv2d(f[3], 1, 1))

    def forward(self, x):
        return self.heads(self.features(x))


UPSTREAM_MODULES = {"inference.models.grconvnet3": (GenerativeResnet, ResidualBlock),
                    "models.ggcnn": (GGCNN,), "models.ggcnn2": (GGCNN2,)}


@pytest.fixture
def upstream_modules(monkeypatch):
    """The fixture classes registered under the upstream module paths while the files are written."""
    for name, classes in UPSTREAM_MODULES.items():
        parts = name.split(".")
        for i in range(1, len(parts)):
            monkeypatch.setitem(sys.modules, ".".join(parts[:i]), types.ModuleType(".".join(parts[:i])))
        mod = types.ModuleType(name)
        for cls in classes:
            setattr(mod, cls.__name__, cls)
            monkeypatch.setattr(cls, "__module__", name)
        monkeypatch.setitem(sys.modules, name, mod)
    yield
    # monkeypatch undoes the registration: the conversion below runs with no upstream class importable


def _randomised(model: nn.Module) -> nn.Module:
    torch.manual_seed(0)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 1.5)
                m.weight.uniform_(0.5, 1.5)
    return model.eval()


def _write(tmp_path, model, name, legacy, whole=True) -> Path:
    path = tmp_path / name
    torch.save(model if whole else model.state_dict(), path, _use_new_zipfile_serialization=not legacy)
    return path


def _upstream_input(rgb, depth, modality):
    """The network input as the upstream code builds it: depth first, minus its mean, clipped; RGB minus its mean."""
    d = (depth - depth.mean(dim=(1, 2, 3), keepdim=True)).clamp(-1, 1)
    c = rgb - rgb.mean(dim=(1, 2, 3), keepdim=True)
    return {"rgbd": torch.cat([d, c], 1), "depth": d, "rgb": c}[modality]


CASES = [("grconvnet", lambda: GenerativeResnet(4, 8), 32, "rgbd"),
         ("ggcnn", lambda: GGCNN(1), 36, "depth"),
         ("ggcnn2", lambda: GGCNN2(1), 32, "depth")]


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
@pytest.mark.parametrize("whole", [True, False], ids=["whole-model", "state-dict"])
@pytest.mark.parametrize("arch, build, size, modality", CASES, ids=[c[0] for c in CASES])
def test_an_upstream_file_converts_and_gives_the_source_outputs(tmp_path, upstream_modules, arch, build, size,
                                                                 modality, legacy, whole):
    source = _randomised(build())
    path = _write(tmp_path, source, f"{arch}.pt", legacy, whole)
    torch.manual_seed(1)
    rgb, depth = torch.rand(2, 3, size, size), 0.5 + torch.rand(2, 1, size, size)
    with torch.no_grad():
        want = source(_upstream_input(rgb, depth, modality))
    out, conv = import_weights(path, tmp_path / "q.pt", input_size=size)
    model, info = load_checkpoint(out)
    assert info["model_name"] == arch and model.modality == modality
    assert info["imported"]["kind"] == ("whole model" if whole else "state dict")
    with torch.no_grad():
        got = model(rgb, depth)
    for w, g in zip(want, got):
        assert torch.allclose(w, g, atol=1e-5), float((w - g).abs().max())


def test_the_grconvnet_file_records_dropout_channels_and_provenance(tmp_path, upstream_modules):
    path = _write(tmp_path, _randomised(GenerativeResnet(4, 8, prob=0.25)), "gr.pt", legacy=True)
    conv = convert(path)
    assert conv.model_kwargs == {"in_channels": 4, "channel_size": 8, "dropout": 0.25, "input_size": 224}
    imp = conv.imported
    assert imp["upstream_class"] == "inference.models.grconvnet3.GenerativeResnet"
    assert imp["project"].startswith("skumra/robotic-grasping") and imp["width_scale_px"] == 112.0
    assert "depth first" in imp["preprocess"]["channels"]


def test_a_pickle_that_would_run_a_command_is_refused_and_nothing_runs(tmp_path):
    marker = tmp_path / "ran"

    class Exploit:
        def __reduce__(self):
            import os
            return (os.system, (f"touch {marker}",))

    path = tmp_path / "evil.pt"
    torch.save({"state_dict": Exploit()}, path)
    with pytest.raises(CheckpointError, match=r"refused to unpickle (posix|os|nt)\.system"):
        read_torch_file(path)
    legacy = tmp_path / "evil_legacy.pt"
    torch.save([Exploit()], legacy, _use_new_zipfile_serialization=False)
    with pytest.raises(CheckpointError, match="refused to unpickle"):
        read_upstream(legacy)
    assert not marker.exists()


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    return err


def test_bad_inputs_are_one_line_errors(tmp_path, upstream_modules, capsys):
    good = _write(tmp_path, _randomised(GGCNN(1)), "gg.pt", legacy=True)
    out = str(tmp_path / "q.pt")
    assert "holds a ggcnn model, not grconvnet" in _one_line_error(
        capsys, ["import-weights", str(good), "--out", out, "--format", "grconvnet"])
    assert "not a state dict" in _one_line_error(
        capsys, ["import-weights", str(good), "--out", out, "--format", "state-dict"])
    raw = good.read_bytes()
    for cut in (len(raw) // 2, 200):
        (tmp_path / "trunc.pt").write_bytes(raw[:cut])
        assert "truncated" in _one_line_error(capsys, ["import-weights", str(tmp_path / "trunc.pt"), "--out", out])
    assert "not found" in _one_line_error(capsys, ["import-weights", str(tmp_path / "nope.pt"), "--out", out])
    with pytest.raises(SystemExit):   # argparse's own one-line usage error for a --format it does not know
        main(["import-weights", str(good), "--out", out, "--format", "keras"])
    assert not Path(out).exists()


def test_an_unknown_class_is_named_in_the_error(tmp_path, capsys):
    path = tmp_path / "other.pt"
    torch.save(nn.Sequential(nn.Conv2d(1, 2, 3), nn.Softplus()), path, _use_new_zipfile_serialization=False)
    assert "torch.nn.modules.activation.Softplus" in _one_line_error(
        capsys, ["import-weights", str(path), "--out", str(tmp_path / "q.pt")])
    torch.save({"a.weight": torch.zeros(2)}, tmp_path / "sd.pt")
    assert "match none of the known layouts" in _one_line_error(
        capsys, ["import-weights", str(tmp_path / "sd.pt"), "--out", str(tmp_path / "q.pt")])


@pytest.mark.skipif(not UPSTREAM_GRCONVNET.is_file(), reason="../shared/data/real-samples is absent")
@pytest.mark.slow
def test_the_published_grconvnet_converts_and_scores_cornell_10_as_its_authors_code(tmp_path):
    from qfaap.data import build_dataset
    from qfaap.metrics import top_grasp_hits

    assert main(["import-weights", str(UPSTREAM_GRCONVNET), "--out", str(tmp_path / "gr.pt")]) == 0
    model, info = load_checkpoint(tmp_path / "gr.pt")
    assert info["model_kwargs"] == {"in_channels": 4, "channel_size": 16, "dropout": 0.1, "input_size": 224}
    ds = build_dataset("cornell", CORNELL_10, split="all", modality="rgbd", input_size=224)
    misses = {p: sorted(h.id for h in top_grasp_hits(model, ds, protocol=p) if not h.hit)
              for p in ("exact", "reference")}
    # the GR-ConvNet authors' evaluate.py gives 8/10 on these images, missing pcd0105 and pcd0107
    assert misses["reference"] == ["pcd0105", "pcd0107"]
    assert len(misses["exact"]) == 1
