import shutil

import pytest

from qfaap.data import build_dataset

HASH = "1a9fa4c269cfcc1b738e43095496b061"


@pytest.fixture
def jacquard_root(real_samples, tmp_path):
    """The real sample in the download's ``Jacquard_Dataset_0/<hash>/`` layout."""
    dst = tmp_path / "Jacquard_Dataset_0" / HASH
    shutil.copytree(real_samples / "jacquard" / HASH, dst)
    return tmp_path


def test_real_jacquard_item(jacquard_root):
    ds = build_dataset("jacquard", jacquard_root, split="all", input_size=300, modality="rgbd")
    item = ds[0]
    assert item["id"] == f"0_{HASH}"
    assert item["rgb"].shape == (3, 300, 300)
    assert item["rects"].shape == (127, 5)
    # Scaled from the 1024 grid (pixel-centre mapping of cv2.resize).
    k = 300 / 1024
    assert item["rects"][0, 0].item() == pytest.approx((470.14815 + 0.5) * k - 0.5, abs=1e-3)
    assert 1.2 < item["depth"].min() < item["depth"].max() < 1.6


def test_stereo_depth_is_inpainted(jacquard_root):
    ds = build_dataset("jacquard", jacquard_root, split="all", depth_kind="stereo")
    assert (ds.raw(0).depth > 0).all()


def test_object_groups_are_hashes(jacquard_root, real_samples):
    other = "2206259551e94d263321831d2245cf06"
    (jacquard_root / "Jacquard_Dataset_0" / other).mkdir()
    for suffix in ("_RGB.png", "_perfect_depth.tiff"):
        shutil.copy(real_samples / "jacquard" / HASH / f"0_{HASH}{suffix}",
                    jacquard_root / "Jacquard_Dataset_0" / other / f"1_{other}{suffix}")
    shutil.copy(real_samples / "jacquard" / other / f"1_{other}_grasps.txt",
                jacquard_root / "Jacquard_Dataset_0" / other)
    ds = build_dataset("jacquard", jacquard_root, split="all")
    assert ds.object_groups(ds.all_entries) == sorted([HASH, other])
    train = build_dataset("jacquard", jacquard_root, split="train", split_mode="object", split_ratio=0.5)
    val = build_dataset("jacquard", jacquard_root, split="val", split_mode="object", split_ratio=0.5)
    assert {e.object_key for e in train.entries}.isdisjoint({e.object_key for e in val.entries})
