"""make-dataset's domain randomisation: knobs, per-scene draws, and what the rendered datasets hold."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from qfaap.cli import main
from qfaap.errors import ConfigError
from qfaap.sim._bullet import SimError
from qfaap.sim.dataset import MANIFEST, DatasetSpec, make_dataset, prepare_out_dir, render_scene
from qfaap.sim.randomize import Randomization, draw_look, load_randomization, resolve_randomization

REPO = Path(__file__).resolve().parents[2]
PRESET = REPO / "configs" / "sim" / "randomize-cornell.yaml"
SIZE = 128          # at 96 px the fixed focal length crops most single objects at the border
SEED, INDEX = 1, 2  # a single scene whose object is labelled at this size, with and without the look


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# --------------------------------------------------------------------------------------------- knobs

def test_the_shipped_preset_file_is_the_cornell_preset():
    assert load_randomization(PRESET) == Randomization()
    assert resolve_randomization("cornell") == Randomization()
    assert resolve_randomization(None) is None and resolve_randomization("none") is None


def test_a_config_file_overrides_some_knobs_and_keeps_the_rest(tmp_path):
    f = tmp_path / "dr.yaml"
    f.write_text("camera_tilt_deg: [2, 3]\ntable_textures: wood\ndepth_hole_value: nan\n")
    rz = load_randomization(f)
    assert rz.camera_tilt_deg == (2.0, 3.0) and rz.table_textures == ("wood",) and rz.depth_hole_value == "nan"
    assert dataclasses.replace(rz, camera_tilt_deg=Randomization().camera_tilt_deg, table_textures=
                               Randomization().table_textures, depth_hole_value="zero") == Randomization()


@pytest.mark.parametrize("text, words", [
    ("camera_tilt: [0, 5]\n", ["camera_tilt", "dr.yaml", "unknown"]),
    ("camera_tilt_deg: [5, 1]\n", ["camera_tilt_deg", "low end"]),
    ("camera_tilt_deg: [1, 2, 3]\n", ["camera_tilt_deg", "range"]),
    ("depth_hole_share: [0, 0.9]\n", ["depth_hole_share", "outside"]),
    ("table_textures: [wood, marble]\n", ["table_textures", "marble"]),
    ("depth_hole_value: minus-one\n", ["depth_hole_value"]),
    ("shadow_prob: lots\n", ["shadow_prob"]),
])
def test_bad_config_values_name_the_key(tmp_path, text, words):
    f = tmp_path / "dr.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_randomization(f)
    assert all(w in str(err.value) for w in words), str(err.value)


def test_cli_bad_config_key_is_a_one_line_error_naming_key_and_file(tmp_path, capsys):
    f = tmp_path / "mine.yaml"
    f.write_text("light_colour: [0, 1]\n")
    out = tmp_path / "d"
    assert main(["make-dataset", "--kind", "single", "--n", "1", "--out", str(out), "--no-progress",
                 "--randomize-config", str(f)]) == 2
    msg = capsys.readouterr().err.strip()
    assert msg.startswith("error: ") and "\n" not in msg and "light_colour" in msg and "mine.yaml" in msg
    assert not out.exists()     # refused before anything was written
    assert main(["make-dataset", "--kind", "single", "--n", "1", "--out", str(out), "--no-progress",
                 "--randomize", "none", "--randomize-config", str(PRESET)]) == 2
    assert "--randomize none" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------- draws

def test_a_look_is_a_pure_function_of_seed_and_index():
    rz = Randomization()
    assert draw_look(rz, 4, 7) == draw_look(rz, 4, 7)
    looks = [draw_look(rz, 4, i) for i in range(6)]
    assert len({lk.lighting for lk in looks}) == 6 and len({lk.table_rgb for lk in looks}) == 6
    assert draw_look(rz, 5, 0) != looks[0]
    # the preset really varies: some plain tables and some textured ones among 40 scenes
    kinds = {draw_look(rz, 0, i).table_texture for i in range(40)}
    assert None in kinds and len(kinds) >= 3


def test_changing_one_knob_leaves_every_other_draw_in_place():
    a = draw_look(Randomization(), 0, 3)
    b = draw_look(Randomization(camera_tilt_deg=(20.0, 25.0)), 0, 3)
    assert b.tilt != a.tilt and math.degrees(b.tilt) >= 20
    assert dataclasses.replace(b, knobs=a.knobs, tilt=a.tilt) == a


# --------------------------------------------------------------------------------------------- manifest

def test_off_keeps_the_manifest_and_on_records_every_knob(tmp_path):
    plain = DatasetSpec(kind="single", seed=3)
    assert plain.manifest() == {"format": "qfaap-sim-dataset", "version": 1, "kind": "single", "seed": 3,
                                "size": 224, "split": "train", "verify_physics": False, "hand_prob": 0.0}
    on = DatasetSpec(kind="single", seed=3, randomize=Randomization())
    assert on.manifest()["randomize"] == json.loads(json.dumps(Randomization().to_dict()))
    out = prepare_out_dir(tmp_path / "dr", on)
    assert json.loads((out / MANIFEST).read_text()) == on.manifest()
    prepare_out_dir(out, on)    # the same settings resume
    other = DatasetSpec(kind="single", seed=3, randomize=Randomization(rgb_noise=(0.0, 1.0)))
    with pytest.raises(SimError, match=r"randomize\.rgb_noise"):
        prepare_out_dir(out, other)
    with pytest.raises(SimError, match="randomize=on"):
        prepare_out_dir(out, plain)


# --------------------------------------------------------------------------------------------- renders

def test_same_seed_and_index_give_identical_bytes_and_a_resume_matches(tmp_path):
    spec = DatasetSpec(kind="single", n=2, seed=SEED, size=SIZE, randomize=Randomization())
    make_dataset(spec, tmp_path / "a", progress=False)
    make_dataset(dataclasses.replace(spec, n=1), tmp_path / "b", progress=False)
    make_dataset(spec, tmp_path / "b", progress=False)       # resumes with scene 1
    a, b = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert a == b and len(a) == 7
    import cv2
    rgb0 = cv2.imread(str(tmp_path / "a" / "00" / "pcd0000r.png"))
    rgb1 = cv2.imread(str(tmp_path / "a" / "00" / "pcd0001r.png"))
    assert np.abs(rgb0.astype(int) - rgb1.astype(int)).mean() > 5   # another scene, another look


def test_off_touches_nothing_of_the_randomisation(monkeypatch):
    import qfaap.sim.dataset as dataset
    from qfaap.sim.scene import Scene

    def refuse(*a, **k):
        raise AssertionError("randomisation used while off")

    for name in ("draw_look", "apply_to_scene", "finish_frame"):
        monkeypatch.setattr(dataset, name, refuse)
    with Scene(size=SIZE) as sc:
        sample = render_scene(sc, DatasetSpec(kind="single", n=1, seed=SEED, size=SIZE), INDEX)
        again = sc.render()     # the scene's own camera and light: what the sample holds
    np.testing.assert_array_equal(sample.rgb, again.rgb)
    np.testing.assert_array_equal(sample.depth, again.depth)


def _jitter() -> Randomization:
    return Randomization(camera_tilt_deg=(8.0, 8.0), focal_scale=(1.05, 1.05), camera_height_m=(-0.05, -0.05),
                         depth_hole_share=(0.0, 0.0), depth_edge_dropout=(0.0, 0.0))


def test_labels_follow_the_jittered_camera():
    from qfaap.sim.labels import rect_to_grasp
    from qfaap.sim.scene import TABLE_TOP, Scene, observation_camera_pose

    rz = _jitter()
    look = draw_look(rz, SEED, INDEX)
    with Scene(size=SIZE) as sc:
        sample = render_scene(sc, DatasetSpec(kind="single", n=1, seed=SEED, size=SIZE, randomize=rz), INDEX)
        assert sc.camera.intrinsics.fx == 612.0                       # the scene's camera is given back
        plain = sc.render()
        camera, pose = look.camera(SIZE), look.camera_pose(observation_camera_pose(), TABLE_TOP)
        seen = camera.render(sc.client, pose, look.lighting)
        (body,) = sample.bodies
        lo, hi = (np.asarray(v) for v in sc.client.getAABB(body))
    assert (plain.seg != sample.seg).mean() > 0.01                    # the camera did move
    np.testing.assert_array_equal(seen.seg, sample.seg)               # the image is that camera's
    rects = sample.rects[body]
    assert len(rects) >= 2
    cols, rows = np.round(rects[:, 0]).astype(int), np.round(rects[:, 1]).astype(int)
    assert (sample.seg[rows, cols] == body).all()
    for r in rects:   # executed through the same camera, every grasp lands inside the object's box
        pos, _, _ = rect_to_grasp(camera, seen, r, TABLE_TOP)
        assert (lo[:2] - 0.003 <= pos[:2]).all() and (pos[:2] <= hi[:2] + 0.003).all(), (r, pos, lo, hi)


@pytest.mark.parametrize("value", ["zero", "nan"])
def test_depth_holes_have_the_asked_share_and_the_loader_fills_them(tmp_path, value):
    from qfaap.data import build_dataset
    from qfaap.data.io import read_depth

    rz = Randomization(depth_hole_share=(0.05, 0.05), depth_edge_dropout=(0.0, 0.0), depth_hole_value=value)
    out = tmp_path / value
    make_dataset(DatasetSpec(kind="single", n=1, seed=SEED, size=SIZE, randomize=rz), out, progress=False)
    depth = read_depth(out / "00" / "pcd0000d.tiff")
    holes = np.isnan(depth) if value == "nan" else depth == 0
    assert holes.sum() == round(0.05 * SIZE * SIZE)
    assert np.isfinite(depth[~holes]).all() and (depth[~holes] > 0.3).all()
    ds = build_dataset("cornell", out, split="all", modality="depth", input_size=SIZE, augment=False)
    filled = ds.raw(0).depth
    assert np.isfinite(filled).all() and (filled > 0.3).all()


def test_edge_dropout_holes_sit_in_the_sensor_shadow_beside_nearer_surfaces():
    from qfaap.sim.scene import TABLE_TOP, Scene, observation_camera_pose

    rz = Randomization(depth_hole_share=(0.0, 0.0), depth_edge_dropout=(1.0, 1.0), depth_edge_px=(3.0, 3.0))
    look = draw_look(rz, SEED, INDEX)
    with Scene(size=SIZE) as sc:
        sample = render_scene(sc, DatasetSpec(kind="single", n=1, seed=SEED, size=SIZE, randomize=rz), INDEX)
        clean = look.camera(SIZE).render(sc.client, look.camera_pose(observation_camera_pose(), TABLE_TOP)).depth
    # with dropout 1, exactly the pixels with a surface >1 cm nearer 1-3 columns to their right are lost
    # (3 px at 224 px scale to 2 px at this size)
    width = round(3.0 * SIZE / 224)
    expect = np.zeros(clean.shape, bool)
    for k in range(1, width + 1):
        expect[:, :-k] |= clean[:, :-k] - clean[:, k:] > 0.01
    holes = sample.depth == 0
    np.testing.assert_array_equal(holes, expect)
    assert holes.sum() > 10
    on_table = sample.seg[holes] == sc.table
    assert on_table.mean() > 0.5     # mostly the table beside the object, as a real sensor's shadow
