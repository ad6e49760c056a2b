import shutil

import numpy as np
import pytest

from qfaap.data import build_dataset, write_cornell_sample
from qfaap.data.io import read_depth
from qfaap.errors import DatasetError
from qfaap.grasp import decode_grasps
from qfaap.metrics import grasp_success


def test_real_sample_loads_with_reference_crop(real_cornell_root):
    ds = build_dataset("cornell", real_cornell_root, split="all")
    assert len(ds) == 1
    raw = ds.raw(0)
    assert raw.rgb.shape == (480, 640, 3) and raw.depth.shape == (480, 640)
    # datasets.md 1.5: the GT-centred 224 crop of pcd0100 starts at top 190, left 173.
    assert ds.crop_box(raw) == (173, 190, 224)
    item = ds[0]
    assert item["rgb"].shape == (3, 224, 224) and 0 <= item["rgb"].min() and item["rgb"].max() <= 1
    assert 0.7 < item["depth"].min() and item["depth"].max() < 2.1
    assert item["rects"].shape == (4, 5)
    assert item["id"] == "pcd0100"


@pytest.mark.parametrize("size,top,left", [(300, 152, 135)])
def test_real_sample_crop_at_300(real_cornell_root, size, top, left):
    ds = build_dataset("cornell", real_cornell_root, split="all", input_size=size)
    assert ds.crop_box(ds.raw(0)) == (left, top, size)


@pytest.mark.parametrize("layout", ["archive/01", "01", "a/b/c", "flat"])
def test_extra_folder_levels(real_samples, tmp_path, layout):
    folder = tmp_path / "root" if layout == "flat" else tmp_path / "root" / layout
    folder.mkdir(parents=True)
    for name in ("pcd0100r.png", "pcd0100d.tiff", "pcd0100cpos.txt"):
        shutil.copy(real_samples / "cornell" / name, folder / name)
    assert len(build_dataset("cornell", tmp_path / "root", split="all")) == 1


def test_regrouped_layout_by_file_type(real_samples, tmp_path):
    for sub, name in (("image", "pcd0100r.png"), ("depth_image", "pcd0100d.tiff"), ("pos_label", "pcd0100cpos.txt")):
        (tmp_path / sub).mkdir()
        shutil.copy(real_samples / "cornell" / name, tmp_path / sub / name)
    ds = build_dataset("cornell", tmp_path, split="all")
    assert ds.raw(0).depth is not None


def test_writer_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (80, 96, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 0.8, (80, 96)).astype(np.float32)
    rects = np.array([[40, 30, 0.4, 20, 10], [60, 50, -1.2, 16, 8]], float)
    paths = write_cornell_sample(tmp_path, 123, rgb, depth, rects)
    assert paths["grasps"] == tmp_path / "01" / "pcd0123cpos.txt"
    np.testing.assert_array_equal(read_depth(paths["depth"]), depth)
    raw = build_dataset("cornell", tmp_path, split="all").raw(0)
    np.testing.assert_array_equal(raw.rgb, rgb)
    # Vertices are rounded on load like the reference loaders: within half a pixel.
    np.testing.assert_allclose(raw.rects[:, :2], rects[:, :2], atol=0.5)
    np.testing.assert_allclose(raw.rects[:, 3:], rects[:, 3:], atol=1.0)


def test_missing_depth_says_to_prepare(real_samples, tmp_path):
    (tmp_path / "01").mkdir()
    for name in ("pcd0100r.png", "pcd0100cpos.txt"):
        shutil.copy(real_samples / "cornell" / name, tmp_path / "01" / name)
    ds = build_dataset("cornell", tmp_path, split="all", modality="rgbd")
    with pytest.raises(DatasetError, match="qfaap prepare-cornell"):
        ds[0]
    rgb_only = build_dataset("cornell", tmp_path, split="all", modality="rgb")
    assert rgb_only[0]["depth"].abs().sum() == 0


def test_missing_root_and_empty_folder(tmp_path):
    with pytest.raises(DatasetError, match="cornell root not found: .*nowhere"):
        build_dataset("cornell", tmp_path / "nowhere")
    with pytest.raises(DatasetError, match="no cornell samples found under"):
        build_dataset("cornell", tmp_path)


def test_cpos_without_rgb_names_the_file(tmp_path):
    (tmp_path / "pcd0100cpos.txt").write_text("1 1\n5 1\n5 3\n1 3\n")
    with pytest.raises(DatasetError, match="pcd0100cpos.txt has no pcd0100r.png"):
        build_dataset("cornell", tmp_path)


def test_eval_labels_decode_to_matching_grasps(toy_cornell_root):
    ds = build_dataset("cornell", toy_cornell_root, split="val", input_size=64, modality="rgbd")
    for i in range(len(ds)):
        item = ds[i]
        t = item["target"]
        pred = decode_grasps(t[0], t[1], t[2], t[3], width_scale=32, min_distance=4)[0]
        assert grasp_success(pred[:, :5], item["rects"].numpy())
