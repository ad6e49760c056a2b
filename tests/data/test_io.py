import math

import cv2
import numpy as np
import pytest

from qfaap.data.io import inpaint_depth, read_corner_rects, read_depth, read_jacquard_rects, read_rgb
from qfaap.errors import DatasetError

JACQ = "jacquard/1a9fa4c269cfcc1b738e43095496b061/0_1a9fa4c269cfcc1b738e43095496b061"


def test_real_pcd0100_test_vector(real_samples):
    rects = read_corner_rects(real_samples / "cornell" / "pcd0100cpos.txt")
    assert rects.shape == (4, 5)
    assert rects[0, 3] == pytest.approx(56.14, abs=0.01)
    assert math.degrees(rects[0, 2]) == pytest.approx(-4.09, abs=0.01)
    expected = [(-4.09, 56.14, 26.08), (-7.52, 53.46, 37.34), (-6.71, 51.35, 26.17), (-2.77, 62.07, 21.02)]
    for r, (deg, length, width) in zip(rects, expected):
        assert (math.degrees(r[2]), r[3], r[4]) == pytest.approx((deg, length, width), abs=0.01)


def test_real_nan_block_dropped(real_samples):
    assert len(read_corner_rects(real_samples / "cornell" / "pcd0165cpos.txt")) == 2
    assert len(read_corner_rects(real_samples / "cornell" / "pcd0132cpos.txt")) == 3


def test_real_jacquard_127_grasps_minus_theta(real_samples):
    rects = read_jacquard_rects(real_samples / f"{JACQ}_grasps.txt")
    assert rects.shape == (127, 5)
    assert rects[0, :2] == pytest.approx((470.14815, 253.89551))
    assert math.degrees(rects[0, 2]) == pytest.approx(-68.2615, abs=1e-4)
    assert (rects[0, 3], rects[0, 4]) == pytest.approx((25.5, 25.6211))


def test_real_jacquard_depth_lzw_and_stereo_holes(real_samples):
    perfect = read_depth(real_samples / f"{JACQ}_perfect_depth.tiff")
    assert perfect.dtype == np.float32 and perfect.shape == (1024, 1024)
    assert 1.2 < perfect.min() and perfect.max() < 1.6
    stereo = read_depth(real_samples / f"{JACQ}_stereo_depth.tiff")
    assert (stereo == -1).sum() > 100
    filled = inpaint_depth(stereo)
    assert (filled > 0).all() and np.isfinite(filled).all()
    keep = stereo > 0
    np.testing.assert_array_equal(filled[keep], stereo[keep])


def test_crlf_and_trailing_spaces(tmp_path):
    p = tmp_path / "pcd0001cpos.txt"
    p.write_bytes(b"253 319.7 \r\n309 324 \r\n307 350 \r\n251 345.7\r\n\r\n")
    assert read_corner_rects(p).shape == (1, 5)
    j = tmp_path / "0_x_grasps.txt"
    j.write_bytes(b"10;20;30;40;50\r\n11;21;31;41;51")  # last line without newline keeps its digits
    assert read_jacquard_rects(j)[1].tolist() == pytest.approx([11, 21, -math.radians(31), 41, 51])


def test_odd_line_count_is_a_clear_error(tmp_path):
    p = tmp_path / "pcd0001cpos.txt"
    p.write_text("1 2\n3 4\n5 6\n")
    with pytest.raises(DatasetError, match=r"3 lines, not a multiple of 4.*pcd0001cpos.txt"):
        read_corner_rects(p)


def test_bad_numbers_name_file_and_line(tmp_path):
    p = tmp_path / "pcd0001cpos.txt"
    p.write_text("1 2\n3 x\n5 6\n7 8\n")
    with pytest.raises(DatasetError, match=r"pcd0001cpos.txt:2"):
        read_corner_rects(p)
    j = tmp_path / "0_y_grasps.txt"
    j.write_text("1;2;3\n")
    with pytest.raises(DatasetError, match=r"0_y_grasps.txt:1"):
        read_jacquard_rects(j)


def test_unreadable_and_missing_images(tmp_path):
    bad = tmp_path / "pcd0001r.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(DatasetError, match="cannot read image.*pcd0001r.png"):
        read_rgb(bad)
    with pytest.raises(DatasetError, match="image not found"):
        read_rgb(tmp_path / "missing.png")
    with pytest.raises(DatasetError, match="depth image not found"):
        read_depth(tmp_path / "missing.tiff")


def test_rgb_is_rgb_order(tmp_path):
    img = np.zeros((4, 4, 3), np.uint8)
    img[..., 2] = 255  # red in BGR
    cv2.imwrite(str(tmp_path / "a.png"), img)
    assert read_rgb(tmp_path / "a.png")[0, 0].tolist() == [255, 0, 0]


def test_inpaint_fills_holes_smoothly():
    d = np.full((20, 20), 1.5, np.float32)
    d[8:12, 8:12] = 0
    d[0, 0] = np.nan
    out = inpaint_depth(d)
    assert np.allclose(out, 1.5, atol=1e-4)
    with pytest.raises(DatasetError):
        inpaint_depth(np.zeros((4, 4), np.float32))
