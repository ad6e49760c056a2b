import numpy as np
import pytest

from qfaap.cli import main
from qfaap.data.io import read_depth
from qfaap.data.pointcloud import pcd_to_depth, prepare_cornell, read_pcd_points
from qfaap.errors import DatasetError

HEADER = ("# .PCD v.7 - Point Cloud Data file format\nFIELDS x y z rgb index\nSIZE 4 4 4 4 4\n"
          "TYPE F F F F U\nCOUNT 1 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n")


def write_pcd(path, xyz, index):
    body = "".join(f"{x:.4f} {y:.4f} {z:.4f} 0 {i}\r\n" for (x, y, z), i in zip(xyz, index))
    path.write_text(HEADER.format(n=len(index)) + body)


def test_pcd_to_depth_is_distance_from_base_in_metres(tmp_path):
    rng = np.random.default_rng(0)
    index = np.sort(rng.choice(480 * 640, 5000, replace=False))
    xyz = rng.uniform(400, 1200, (len(index), 3))
    write_pcd(tmp_path / "pcd0100.txt", xyz, index)
    depth = pcd_to_depth(tmp_path / "pcd0100.txt")
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    rows, cols = np.divmod(index, 640)
    np.testing.assert_allclose(depth[rows, cols], np.linalg.norm(xyz, axis=1) / 1000, rtol=1e-6)
    assert (depth > 0).all()  # holes inpainted


def test_prepare_cornell_writes_skips_and_resumes(tmp_path):
    for sid in (100, 101):
        folder = tmp_path / "01"
        folder.mkdir(exist_ok=True)
        write_pcd(folder / f"pcd0{sid}.txt", [[1000, 0, 0], [0, 2000, 0]], [0, 640 * 480 - 1])
    results = list(prepare_cornell(tmp_path))
    assert [w for _, w in results] == [True, True]
    tiff = tmp_path / "01" / "pcd0100d.tiff"
    assert read_depth(tiff)[0, 0] == pytest.approx(1.0)
    assert [w for _, w in prepare_cornell(tmp_path)] == [False, False]
    assert not list((tmp_path / "01").glob(".*tmp"))  # no temporary leftovers


def test_prepare_cornell_cli(tmp_path, capsys):
    (tmp_path / "01").mkdir()
    write_pcd(tmp_path / "01" / "pcd0100.txt", [[1000, 0, 0]], [5])
    assert main(["prepare-cornell", str(tmp_path)]) == 0
    assert "1 depth TIFFs written, 0 already present" in capsys.readouterr().out
    assert main(["prepare-cornell", str(tmp_path / "missing")]) == 2
    assert "error: Cornell root not found" in capsys.readouterr().err


def test_bad_point_clouds(tmp_path):
    p = tmp_path / "pcd0100.txt"
    p.write_text("FIELDS x y z\n1 2 3\n")
    with pytest.raises(DatasetError, match="no 'DATA' header"):
        read_pcd_points(p)
    p.write_text(HEADER.format(n=1) + "1 2 3\n")
    with pytest.raises(DatasetError, match="3 columns"):
        read_pcd_points(p)
    p.write_text(HEADER.format(n=1) + "1 2 3 0 99999999\n")
    with pytest.raises(DatasetError, match="no point has a pixel index"):
        pcd_to_depth(p)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no Cornell point clouds"):
        list(prepare_cornell(tmp_path / "empty"))
