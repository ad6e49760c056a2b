import numpy as np
import pytest
import torch

from qfaap.data import build_dataset, collate_grasp_batch
from qfaap.data.splits import image_wise, object_wise, sorted_tail
from qfaap.errors import ConfigError
from qfaap.grasp import decode_grasps
from qfaap.metrics import grasp_success


def test_image_wise_split_matches_reference_draw():
    n = 885
    order = list(range(n))
    np.random.seed(123)
    np.random.shuffle(order)  # what the GR-ConvNet / QFAAP scripts do
    assert image_wise(n, "train") == sorted(order[:796])
    assert image_wise(n, "val") == sorted(order[796:])
    assert set(image_wise(n, "train")).isdisjoint(image_wise(n, "val"))
    assert image_wise(n, "train", seed=1) != image_wise(n, "train")


def test_object_and_sorted_splits():
    groups = [f"obj{i // 3}" for i in range(30)]
    tr, va = object_wise(groups, "train"), object_wise(groups, "val")
    assert sorted(tr + va) == list(range(30))
    assert {groups[i] for i in tr}.isdisjoint({groups[i] for i in va})
    assert sorted_tail(10, "val") == [9]
    with pytest.raises(ConfigError, match="split ratio"):
        sorted_tail(10, "val", ratio=1.5)


def test_augmentation_only_in_training(toy_cornell_root):
    val = build_dataset("cornell", toy_cornell_root, split="val", input_size=64)
    a, b = val[0], val[0]
    assert torch.equal(a["rgb"], b["rgb"]) and torch.equal(a["target"], b["target"])
    train = build_dataset("cornell", toy_cornell_root, split="train", input_size=64)
    torch.manual_seed(0)
    views = [train[0]["rgb"] for _ in range(8)]
    assert any(not torch.equal(views[0], v) for v in views[1:])


@pytest.mark.parametrize("zoom,k", [(1.0, 1), (0.6, 2), (0.8, 3), (0.5, 0)])
def test_augmented_labels_follow_the_image(toy_cornell_root, zoom, k):
    ds = build_dataset("cornell", toy_cornell_root, split="all", input_size=64)
    raw = ds.raw(3)
    _assert_labels_on_the_object(ds.prepare(raw, zoom=zoom, rotations=k))


def _assert_labels_on_the_object(item) -> None:
    """The label maps are drawn from the transformed rectangles, which must still sit on the transformed
    object: the image differs from the table colour under every quality pixel, and the maps decode to a hit."""
    t = item["target"]
    table = torch.median(item["rgb"].reshape(3, -1), dim=1).values.view(3, 1, 1)
    on_object = (item["rgb"] - table).abs().amax(0) > 0.12
    q = t[0] > 0
    assert q.any() and on_object[q].float().mean() > 0.9
    pred = decode_grasps(t[0], t[1], t[2], t[3], width_scale=32, min_distance=4)[0]
    assert grasp_success(pred[:, :5], item["rects"].numpy())


def test_collate_keeps_rects_as_list(toy_cornell_root):
    ds = build_dataset("cornell", toy_cornell_root, split="all", input_size=64)
    batch = collate_grasp_batch([ds[0], ds[1], ds[2]])
    assert batch["rgb"].shape == (3, 3, 64, 64) and batch["target"].shape == (3, 4, 64, 64)
    assert isinstance(batch["rects"], list) and len(batch["rects"]) == 3 and len(batch["id"]) == 3


def test_bad_options_are_clear(toy_cornell_root):
    with pytest.raises(ConfigError, match="unknown modality 'rgbx'"):
        build_dataset("cornell", toy_cornell_root, modality="rgbx")
    with pytest.raises(ConfigError, match="unknown dataset 'cornel'; known: cornell, jacquard, ocid"):
        build_dataset("cornel", toy_cornell_root)
    with pytest.raises(ConfigError, match="unknown split 'test'"):
        build_dataset("cornell", toy_cornell_root, split="test")


@pytest.mark.parametrize("angle", [0.4, 1.3, 2.9, -2.2])
def test_any_angle_labels_follow_the_image(toy_cornell_root, angle):
    """A turn by any angle moves the rectangles with the pixels (the same check as the quarter turns)."""
    ds = build_dataset("cornell", toy_cornell_root, split="all", input_size=64)
    _assert_labels_on_the_object(ds.prepare(ds.raw(3), zoom=0.8, angle=angle))


def test_a_quarter_turn_by_angle_matches_the_exact_one(toy_cornell_root):
    ds = build_dataset("cornell", toy_cornell_root, split="all", input_size=64)
    raw = ds.raw(2)
    exact = ds.prepare(raw, rotations=1)
    resampled = ds.prepare(raw, angle=np.pi / 2)
    np.testing.assert_allclose(resampled["rects"].numpy(), exact["rects"].numpy(), atol=1e-3)
    # the pixels agree but for the interpolation at the crop's edge, where the turned image reaches past
    assert (resampled["rgb"] - exact["rgb"]).abs()[:, 2:-2, 2:-2].max() < 0.02


def test_training_draws_any_angle_only_when_asked(toy_cornell_root):
    quarter = build_dataset("cornell", toy_cornell_root, split="train", input_size=64, zoom_range=(1.0, 1.0))
    anyway = build_dataset("cornell", toy_cornell_root, split="train", input_size=64, zoom_range=(1.0, 1.0),
                           rotation="any")

    def angles(ds):
        torch.manual_seed(0)
        return {round(float(ds[0]["rects"][0, 2]), 3) for _ in range(12)}

    base = float(build_dataset("cornell", toy_cornell_root, split="train", input_size=64, augment=False)[0][
        "rects"][0, 2])
    # quarter turns leave a rectangle's angle at its own value modulo pi/2; any angle does not
    assert all(abs(((a - base) / (np.pi / 2)) - round((a - base) / (np.pi / 2))) < 1e-2 for a in angles(quarter))
    assert len(angles(anyway)) > 6
    with pytest.raises(ConfigError, match="unknown rotation 'free'; use one of quarter, any"):
        build_dataset("cornell", toy_cornell_root, rotation="free")
