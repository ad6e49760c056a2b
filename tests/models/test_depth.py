"""The depth kinds (qfaap.models.depth): the table fitted to the depth itself, and what a model feeds."""

from pathlib import Path

import numpy as np
import pytest
import torch

from qfaap.errors import CheckpointError, ConfigError
from qfaap.models import create_model, load_checkpoint, save_checkpoint
from qfaap.models.depth import DEPTH_KINDS, depth_input, fit_table_surface, table_height

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real-samples"
S = 96


def _scene(surface: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth (1 x 1 x S x S, metres) of a table with a 40 mm box and a 15 mm disc on it, and the true heights."""
    v, u = np.mgrid[0:S, 0:S] / (S - 1) - 0.5
    if surface == "tilted":           # a plane seen by an oblique pinhole camera: 1/z is affine, z is not
        table = 1.0 / (1.45 - 0.55 * v - 0.10 * u)
    else:                             # Cornell's distance-from-base field: steep and curved
        table = 1.0 / (0.95 - 0.35 * v - 0.08 * u + 0.15 * v * v - 0.05 * u * v)
    height = np.zeros((S, S))
    height[20:50, 30:70] = 0.040
    height[(u - 0.25) ** 2 + (v - 0.3) ** 2 < 0.01] = 0.015
    depth = table - height
    return torch.tensor(depth, dtype=torch.float32)[None, None], torch.tensor(height, dtype=torch.float32)


@pytest.mark.parametrize("surface", ["tilted", "curved"])
def test_height_recovers_objects_on_any_table(surface):
    depth, truth = _scene(surface)
    h = table_height(depth)[0, 0]
    assert (h - truth).abs().max() < 1e-3, surface
    # the mean-subtracted distance the reference feeds keeps the table's ramp: 10 times the box in size
    ramp = depth_input(depth, "distance")[0, 0]
    assert ramp[truth == 0].max() - ramp[truth == 0].min() > 0.2


def test_fit_is_per_image_and_gradient_flows_to_depth():
    a, ta = _scene("tilted")
    b, tb = _scene("curved")
    both = torch.cat([a, b]).requires_grad_(True)
    h = table_height(both)
    torch.testing.assert_close(h[0, 0], table_height(a)[0, 0])
    torch.testing.assert_close(h[1, 0], table_height(b)[0, 0])
    h.sum().backward()
    # the surface is fitted without gradient: d height / d depth is -1 inside the clip range
    assert torch.all(both.grad[(h > -0.05) & (h < 0.5)] == -1)


def test_a_flat_or_empty_view_reads_zero():
    flat = torch.full((2, 1, 32, 32), 0.8)
    assert torch.count_nonzero(table_height(flat).abs() > 1e-5) == 0
    assert fit_table_surface(flat).shape == flat.shape


def test_models_record_their_depth_kind(tmp_path):
    torch.manual_seed(0)
    model = create_model("grconvnet", modality="rgbd", depth_kind="height", channel_size=8, input_size=64).eval()
    save_checkpoint(tmp_path / "h.pt", model)
    loaded, info = load_checkpoint(tmp_path / "h.pt")
    assert loaded.depth_kind == "height" and info["depth_kind"] == "height"
    depth, _ = _scene("curved")
    depth = torch.nn.functional.interpolate(depth, size=64)
    rgb = torch.rand(1, 3, 64, 64)
    torch.testing.assert_close(loaded(rgb, depth).stack(), model(rgb, depth).stack())
    # the same weights reading the stored depth give another answer: the kind changes the input
    loaded.depth_kind = "distance"
    assert not torch.allclose(loaded(rgb, depth).stack(), model(rgb, depth).stack())


def test_a_checkpoint_without_the_key_is_distance(tmp_path):
    """Checkpoints written before depth kinds existed load and behave as before."""
    model = create_model("ggcnn", modality="depth", input_size=48, channel_size=4)
    save_checkpoint(tmp_path / "m.pt", model)
    data = torch.load(tmp_path / "m.pt", weights_only=True)
    del data["depth_kind"]
    torch.save(data, tmp_path / "old.pt")
    old, _ = load_checkpoint(tmp_path / "old.pt")
    assert old.depth_kind == "distance"
    d = 0.6 + 0.1 * torch.rand(1, 1, 48, 48)
    expected = (d - d.mean()).clamp(-1, 1)
    torch.testing.assert_close(old.preprocess(None, d), expected)
    data["depth_kind"] = "elevation"
    torch.save(data, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="bad.pt: depth_kind 'elevation' is not one of distance, height"):
        load_checkpoint(tmp_path / "bad.pt")


def test_depth_kind_errors_are_clear():
    assert DEPTH_KINDS == ("distance", "height")
    with pytest.raises(ConfigError, match="'height' needs a model that reads depth"):
        create_model("grconvnet", modality="rgb", depth_kind="height")
    with pytest.raises(ConfigError, match="'metres' is not a depth kind"):
        create_model("grconvnet", modality="rgbd", depth_kind="metres")
    model = create_model("ggcnn", modality="depth")
    with pytest.raises(ValueError, match="not a depth kind"):
        model.depth_kind = "z"


@pytest.mark.skipif(not (REAL / "cornell-10").is_dir(), reason="needs ../shared/data/real-samples/cornell-10")
def test_real_cornell_crops_read_a_flat_table():
    """On the real distance-from-base TIFFs the fitted table holds most of each crop within 5 mm."""
    from qfaap.data import build_dataset

    ds = build_dataset("cornell", REAL / "cornell-10", split="all", modality="rgbd", augment=False)
    within = []
    for i in range(len(ds)):
        item = ds[i]
        h = table_height(item["depth"][None])[0, 0]
        within.append(float((h.abs() < 0.005).float().mean()))
        # the stored depth spans tens of centimetres over the crop's table; the height does not
        assert float(item["depth"].max() - item["depth"].min()) > 0.2
    assert np.median(within) > 0.9, within


@pytest.mark.skipif(not (REAL / "dexycb-dev").is_dir(), reason="needs ../shared/data/real-samples/dexycb-dev")
@pytest.mark.parametrize("view", ["140122073562", "141722075121"])
def test_real_rgbd_frames_read_a_flat_table_at_any_camera_pose(view):
    """A RealSense table seen obliquely (140122073562) and nearly top-down: the fit holds the table at 0 and
    lifts the hand and arm above it."""
    import cv2

    from qfaap.data.io import inpaint_depth, read_depth

    for path in sorted((REAL / "dexycb-dev").glob(f"{view}_depth_*.png")):
        depth = inpaint_depth(read_depth(path, scale=0.001))
        h, w = depth.shape
        left = (w - h) // 2
        crop = cv2.resize(depth[:, left:left + h], (224, 224), interpolation=cv2.INTER_AREA)
        height = table_height(torch.from_numpy(crop)[None, None])[0, 0]
        assert float((height.abs() < 0.005).float().mean()) > 0.75, path.name
        assert float((height > 0.03).float().mean()) > 0.02, path.name    # the hand and arm stand out


@pytest.mark.skipif(not (REAL / "jacquard").is_dir(), reason="needs ../shared/data/real-samples/jacquard")
def test_a_jacquard_render_reads_a_flat_table():
    from qfaap.data.jacquard import JacquardDataset

    ds = JacquardDataset(REAL / "jacquard", split="all", modality="rgbd", augment=False)
    # the sample with its RGB image (the other folder holds a grasp file only)
    item = ds[next(i for i, e in enumerate(ds.entries) if e.stem.startswith("0_1a9fa4c2"))]
    h = table_height(item["depth"][None])[0, 0]
    assert float((h.abs() < 0.005).float().mean()) > 0.9
    assert 0.03 < float(h.max()) < 0.2      # the object stands out by centimetres, the table by none


def test_the_log_lines_name_the_depth_a_model_reads():
    assert create_model("grconvnet", input_size=48, channel_size=8).inputs == "rgb, 48px"
    rgbd = create_model("grconvnet", modality="rgbd", input_size=48, channel_size=8, depth_kind="height")
    assert rgbd.inputs == "rgbd, height depth, 48px"
