import numpy as np
import pytest

from qfaap.data import build_dataset, write_ocid_sample, write_ocid_split
from qfaap.data.io import read_depth
from qfaap.errors import DatasetError


def _write_fixture(root, n=6):
    rng = np.random.default_rng(0)
    written = []
    for i in range(n):
        seq = f"ARID20/table/top/seq{i // 2:02d}"
        name = f"result_2018-08-21-14-44-{i:02d}.png"
        rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        depth = rng.uniform(0.5, 1.2, (48, 64)).astype(np.float32)
        rects = np.array([[20 + i, 24, 0.3, 14, 8], [40, 20, -0.9, 10, 6]])
        sem = rng.integers(0, 32, (48, 64)).astype(np.uint8)
        write_ocid_sample(root, seq, name, rgb, depth, rects, semantic_mask=sem, instance_mask=sem)
        written.append((seq, name, rgb, depth, rects))
    write_ocid_split(root, "training_0", [(s, n) for s, n, *_ in written[:4]])
    write_ocid_split(root, "validation_0", [(s, n) for s, n, *_ in written[4:]])
    return written


def test_ocid_round_trip_and_official_split(tmp_path):
    written = _write_fixture(tmp_path)
    seq, name, rgb, depth, rects = written[0]
    assert (tmp_path / seq / "rgb" / name).is_file()
    assert (tmp_path / seq / "Annotations" / (name[:-4] + ".txt")).is_file()
    # uint16 millimetres on disk.
    raw_mm = read_depth(tmp_path / seq / "depth" / name)
    assert raw_mm.max() > 400
    train = build_dataset("ocid", tmp_path, split="train", split_mode="official", input_size=48)
    val = build_dataset("ocid", tmp_path, split="val", split_mode="official", input_size=48)
    assert len(train) == 4 and len(val) == 2
    r = train.raw(0)
    np.testing.assert_array_equal(r.rgb, rgb)
    np.testing.assert_allclose(r.depth, depth, atol=6e-4)
    np.testing.assert_allclose(r.rects[:, :2], rects[:, :2], atol=0.5)
    assert r.id == f"{seq}/{name[:-4]}"
    item = val[0]
    assert item["rgb"].shape == (3, 48, 48) and item["rects"].shape == (2, 5)


def test_ocid_image_and_object_splits(tmp_path):
    _write_fixture(tmp_path)
    assert len(build_dataset("ocid", tmp_path, split="all")) == 6
    tr = build_dataset("ocid", tmp_path, split="train", split_mode="object", split_ratio=0.6)
    va = build_dataset("ocid", tmp_path, split="val", split_mode="object", split_ratio=0.6)
    assert {e.seq for e in tr.entries}.isdisjoint({e.seq for e in va.entries})


def test_ocid_split_file_errors(tmp_path):
    _write_fixture(tmp_path)
    (tmp_path / "data_split" / "validation_0.txt").write_text("no-comma-here\n")
    with pytest.raises(DatasetError, match=r"validation_0.txt:1"):
        build_dataset("ocid", tmp_path, split="val", split_mode="official")
    (tmp_path / "data_split" / "training_0.txt").unlink()
    with pytest.raises(DatasetError, match="split file not found.*training_0.txt"):
        build_dataset("ocid", tmp_path, split="train", split_mode="official")


def test_cornell_has_no_official_split(toy_cornell_root):
    with pytest.raises(Exception, match="no official split"):
        build_dataset("cornell", toy_cornell_root, split_mode="official")
