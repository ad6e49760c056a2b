"""scripts/results/real_hands.py and real_data.py: the real-hands truth on small synthetic frames (keypoints, blocks,
a grasp -> its class and jaw distance), the refusal of held-out data, and the protocol on the shared DexYCB
frames with a tiny model."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from helpers import load_script, write_tiny_assets

from qfaap.sim.camera import Intrinsics

INTR = Intrinsics(160, 120, 200.0, 200.0, 79.5, 59.5)
TABLE_Z = 0.8


@pytest.fixture(scope="module")
def rh():
    return load_script("results/real_hands")


@pytest.fixture(scope="module")
def rd():
    return load_script("results/real_data")


def _scene(rh):
    """A straight-down view of a table at 0.8 m: a blue block the hand touches, a green one apart, and a forearm
    strip from the wrist to the top border; returns the frame (keypoints on the hand)."""
    depth = np.full((120, 160), TABLE_Z, np.float32)
    rgb = np.full((120, 160, 3), (30, 40, 40), np.uint8)            # the black table
    rgb[60:75, 60:80] = (20, 120, 255)                               # blue block, 30 mm high
    depth[60:75, 60:80] = TABLE_Z - 0.030
    rgb[90:105, 120:140] = (150, 255, 170)                           # pale green block, 30 mm high
    depth[90:105, 120:140] = TABLE_Z - 0.030
    rgb[0:45, 34:46] = (255, 255, 255)                               # the over-exposed forearm, 70 mm up
    depth[0:45, 34:46] = TABLE_Z - 0.070
    depth[0:20, 37:43] = np.nan                                      # part of it without depth
    kps = np.zeros((21, 3))
    # a hand from the wrist (40, 46) to the fingertips on the blue block's left edge, 35 mm up (5 mm above it)
    kps[:, 0], kps[:, 1], kps[:, 2] = np.linspace(40, 62, 21), np.linspace(46, 65, 21), 1
    for x, y in kps[:, :2]:
        r, c = int(round(y)), int(round(x))
        depth[r - 2:r + 3, c - 2:c + 3] = np.minimum(depth[r - 2:r + 3, c - 2:c + 3], TABLE_Z - 0.035)
        rgb[r - 2:r + 3, c - 2:c + 3] = (230, 180, 160)
    kps[20] = [150.0, 5.0, 0]                                        # a stale point: not visible, never counted
    return rh.RealFrame("141722075121", 0, rgb, depth, INTR, kps)


def test_truth_finds_the_held_and_the_free_block_and_the_forearm(rh):
    frame = _scene(rh)
    t = rh.truth_of(frame)
    assert t.has_hand and np.isfinite(t.p3d[:20]).all() and not np.isfinite(t.p3d[20]).any()
    assert t.held == {"blue": True, "green": False} and t.two_blocks
    assert t.blocks["blue"][65, 70] and t.blocks["green"][95, 130] and not t.blocks["green"][65, 70]
    assert t.arm[5, 40] and t.arm[30, 40] and not t.arm[100, 20]     # the strip, its hole included; not the table
    # classes of grasp centres (original pixels)
    assert rh.outcome(130, 97, t) == "free block"
    assert rh.outcome(72, 68, t) == "held block"                    # on the held block, though inside the hull
    assert rh.outcome(40, 10, t) == "hand or arm"                   # on the forearm, where it has no depth
    assert rh.outcome(50, 55, t) == "hand or arm"                   # on the hand
    assert rh.outcome(140, 20, t) == "table"
    assert rh.outcome(400, 20, t) == "table"                        # outside the frame


def test_the_block_far_from_the_hand_is_free_and_a_frame_without_a_hand_has_none(rh):
    frame = _scene(rh)
    kps = frame.keypoints.copy()
    kps[:, 2] = 0                                                   # nothing visible
    t = rh.truth_of(frame._replace(keypoints=kps))
    assert not t.has_hand and t.held == {"blue": False, "green": False} and not t.two_blocks
    assert not t.arm.any() and len(t.arm_points) == 0


def test_pad_box_distance_measures_from_the_nearer_finger_pad(rh):
    pts = np.array([[0.0, 0.0, 5.0],       # between the pads: inner away
                    [45.0, 0.0, 5.0],      # inside a pad
                    [-61.0, 0.0, 5.0],     # beyond the other pad's back by 5
                    [50.0, 19.0, 14.0]])   # beside a pad by 3 across, 4 above
    d = rh.pad_box_distance(pts, 42.0, 56.0, 32.0, 10.0)
    np.testing.assert_allclose(d, [42.0, 0.0, 5.0, 5.0])


def _truth_with_keypoint(rh, point):
    p3d = np.full((21, 3), np.nan)
    p3d[0] = point
    empty = np.zeros((120, 160), bool)
    return rh.Truth(p3d, empty, empty, empty, np.zeros((0, 3)), {}, {})


def test_jaw_distance_of_a_grasp_is_its_pads_distance_to_the_hand(rh):
    from qfaap.policy.config import PolicyConfig

    cfg = PolicyConfig()
    depth = np.full((120, 160), TABLE_Z, np.float32)
    # a grasp at the image centre, closing along x, 40 px wide: 160 mm seen, so the stroke is the full 84 mm;
    # the fingers sweep out to 56 mm from the centre, from the TCP 10 mm below the surface up to it
    grasp = np.array([79.5, 59.5, 0.0, 40.0, 20.0, 0.9])
    tcp_z = TABLE_Z + cfg.grasp_depth
    outer = cfg.max_stroke / 2 + 0.014
    for offset_mm in (10.0, 25.0):
        t = _truth_with_keypoint(rh, [outer + offset_mm / 1000.0, 0.0, tcp_z - 0.005])
        assert rh.jaw_hand_mm(grasp, depth, INTR, cfg, t) == pytest.approx(offset_mm, abs=0.01)
    for point in ([-0.050, 0.005, tcp_z - 0.002], [0.010, 0.0, tcp_z - 0.005]):   # on a pad; between the jaws
        t = _truth_with_keypoint(rh, point)
        assert rh.jaw_hand_mm(grasp, depth, INTR, cfg, t) == pytest.approx(0.0, abs=1e-6)
    above = _truth_with_keypoint(rh, [0.0, 0.0, TABLE_Z - 0.020])   # 20 mm above the seen surface
    assert rh.jaw_hand_mm(grasp, depth, INTR, cfg, above) == pytest.approx(20.0, abs=0.01)
    no_hand = _truth_with_keypoint(rh, [np.nan] * 3)
    assert np.isnan(rh.jaw_hand_mm(grasp, depth, INTR, cfg, no_hand))


CVAT = """<?xml version="1.0" encoding="utf-8"?>
<annotations><meta><project><tasks>
  <task><id>7</id><name>141122079464</name><size>3</size></task>
  <task><id>8</id><name>141722075121</name><size>3</size></task>
</tasks></project></meta>
<track id="0" label="00" source="manual" task_id="7">
  <points frame="0" keyframe="1" outside="0" occluded="0" points="not,numbers" z_order="0"></points>
</track>
<track id="1" label="00" source="manual" task_id="8">
  <points frame="3" outside="0" occluded="0" keyframe="1" points="10.5,20.25" z_order="0"></points>
  <points frame="4" outside="0" occluded="1" keyframe="1" points="11.0,21.0" z_order="0"></points>
  <points frame="5" outside="0" occluded="0" keyframe="0" points="11.0,21.0" z_order="0"></points>
</track>
<track id="2" label="03" source="manual" task_id="8">
  <points keyframe="1" frame="3" occluded="0" outside="0" points="1,2" z_order="0"></points>
  <points keyframe="0" frame="4" occluded="0" outside="1" points="1,2" z_order="0"></points>
</track>
</annotations>
"""


def test_cvat_keypoints_of_a_development_view_with_frames_offset_and_stale_points_hidden(rd):
    kps = rd.parse_cvat(CVAT.encode(), ["141722075121"])   # the held-out task's points are never parsed
    assert set(kps) == {"141722075121"} and sorted(kps["141722075121"]) == [0, 1, 2]
    per = kps["141722075121"]
    assert per[0][0] == [10.5, 20.25, 1] and per[0][3] == [1.0, 2.0, 1]
    assert per[1][0] == [11.0, 21.0, 0]          # occluded
    assert per[2][0] == [11.0, 21.0, 0]          # after the track's last keyframe: a stale copy
    assert per[1][3] == [1.0, 2.0, 0]            # outside
    assert per[2][3] == [0.0, 0.0, 0] and per[0][5] == [0.0, 0.0, 0]   # no points at all


@pytest.mark.parametrize("argv, needle", [
    (["dexycb", "--views", "141722075121", "141122079464"], "141122079464 are held out"),
    (["dexycb", "--frames", "0", "80"], "frame(s) 80 have no keypoint labels"),
    (["handseg", "--images", "10", "11"], "image(s) 11 are held out"),
])
def test_the_extractor_refuses_held_out_data_before_reading_anything(rd, tmp_path, argv, needle):
    missing = tmp_path / "no-such-mirror"
    with pytest.raises(SystemExit) as exc:
        rd.main([argv[0], str(missing), str(tmp_path / "out"), *argv[1:]])
    assert needle in str(exc.value) and "\n" not in str(exc.value)
    assert not (tmp_path / "out").exists()
    with pytest.raises(SystemExit, match="held out"):
        rd.parse_cvat(CVAT.encode(), ["141122079464"])


def test_the_protocol_refuses_a_held_out_view_in_its_data(rh, tmp_path):
    (tmp_path / "141122079464_color_000000.jpg").write_bytes(b"")   # never read: refused by its name
    with pytest.raises(SystemExit, match="141122079464 are held out"):
        rh.load_frames([tmp_path], 0.001)


def test_the_protocol_runs_on_the_shared_frames_and_its_markdown_rebuilds_from_the_csv(rh, real_samples, tmp_path):
    data = real_samples / "dexycb-dev"
    if not data.is_dir():
        pytest.skip(f"{data} not available")
    ckpt, patch = write_tiny_assets(tmp_path, input_size=72)
    out = tmp_path / "run"
    assert rh.main(["--data", str(data), "--out", str(out), "--checkpoint", str(ckpt), "--patch", str(patch),
                    "--figure", "141722075121_000030"]) == 0
    rows = list(csv.DictReader(open(out / "frames.csv", newline="")))
    assert len(rows) == 5 * 4 and {r["outcome"] for r in rows} <= set(rh.OUTCOMES)
    # the truth of the five frames: a hand holding the blue block, the green one free
    assert all(r["has_hand"] == "True" and r["held"] == "blue" and r["two_blocks"] == "True" for r in rows)
    summary = list(csv.DictReader(open(out / "summary.csv", newline="")))
    assert [r["method"] for r in summary if r["table"] == "methods"] == list(rh.DEFAULT_METHODS)
    for r in summary[:4]:
        assert r["model"] == str(ckpt)      # not a shipped model: named by its path
        assert r["frames"] == "5" and r["two_block_frames"] == "5" and r["hand_frames"] == "5"
        assert sum(int(r[k]) for k in ("on_hand_or_arm", "on_held_block", "on_free_block", "on_table",
                                       "no_grasp")) == 5
    seg = next(r for r in summary if r["table"] == "segmenter")
    assert seg["segmenter"] == rh.run_frames_default("segmenter") and int(seg["keypoints"]) > 50
    assert (out / "real_hands.png").is_file()
    rebuilt = tmp_path / "again.md"
    assert rh.main(["--from-csv", str(out / "summary.csv"), "--out", str(rebuilt)]) == 0
    assert rebuilt.read_bytes() == (out / "real_hands.md").read_bytes()
    (out / "summary.made_by.txt").unlink()
    with pytest.raises(SystemExit, match="summary.made_by.txt: missing"):
        rh.main(["--from-csv", str(out / "summary.csv"), "--out", str(rebuilt)])


def test_a_shipped_model_is_named_in_the_tables_by_its_name(rh):
    from qfaap.shipped.registry import DEFAULT_MODEL, shipped_model, shipped_names

    assert rh.model_label("") == DEFAULT_MODEL
    for name in shipped_names():
        assert rh.model_label(str(shipped_model(name).checkpoint)) == name
    assert rh.model_label("elsewhere/model.pt") == "elsewhere/model.pt"
