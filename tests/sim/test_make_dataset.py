import json
import os

import numpy as np
import pytest

from qfaap.cli import main
from qfaap.data import build_dataset
from qfaap.data.io import read_corner_rects
from qfaap.sim.dataset import MANIFEST, DatasetSpec, make_dataset, ocid_location

N = 20


@pytest.fixture(scope="module")
def single_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim_cornell")
    stats = make_dataset(DatasetSpec(kind="single", n=N, seed=3), root, workers=2, progress=False)
    return root, stats


@pytest.fixture(scope="module")
def clutter_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim_ocid")
    stats = make_dataset(DatasetSpec(kind="clutter", n=N, seed=3), root, workers=2, progress=False)
    return root, stats


@pytest.mark.slow
def test_single_scenes_load_as_cornell(single_root):
    root, stats = single_root
    assert len(stats) == N and all(s.objects == 1 for s in stats)
    assert all(c >= 1 for s in stats for c in s.rects_per_object)
    ds = build_dataset("cornell", root, split="all", modality="rgbd", input_size=224, augment=False)
    assert len(ds) == N
    item = ds[0]
    assert item["rgb"].shape == (3, 224, 224) and item["depth"].shape == (1, 224, 224)
    assert len(item["rects"]) >= 1 and float(item["target"][0].max()) == 1.0
    d = item["depth"].numpy()
    assert 0.5 < float(np.median(d)) < 0.8        # camera ~0.65 m above the table


@pytest.mark.slow
def test_clutter_scenes_load_as_ocid(clutter_root):
    root, stats = clutter_root
    assert len(stats) == N
    ds = build_dataset("ocid", root, split="all", split_mode="official", modality="rgb", input_size=224,
                       augment=False)
    assert len(ds) == N
    import cv2
    for s in stats:
        seq, name = ocid_location(s.index)
        inst = cv2.imread(str(root / seq / "seg_mask_instances_combi" / name), cv2.IMREAD_UNCHANGED)
        rects = read_corner_rects(root / seq / "Annotations" / (name[:-4] + ".txt"))
        # objects no grasp can reach are taken out of the scene, so fewer than 10 may remain
        assert inst.max() == s.objects >= 5
        assert len(rects) == sum(s.rects_per_object)
        # every object in the image has a rectangle centred on it
        assert all(c >= 1 for c in s.rects_per_object)
        centres = np.round(rects[:, :2]).astype(int)
        near = cv2.dilate((inst > 0).astype(np.uint8), np.ones((3, 3), np.uint8))   # vertices are rounded
        assert near[centres[:, 1], centres[:, 0]].all()
        on = cv2.dilate(inst, np.ones((3, 3), np.uint8))[centres[:, 1], centres[:, 0]]
        assert set(range(1, s.objects + 1)) <= set(on.tolist())
    train = (root / "data_split" / "training_0.txt").read_text().split()
    val = (root / "data_split" / "validation_0.txt").read_text().split()
    assert len(train) + len(val) == N and val


@pytest.mark.slow
def test_resume_skips_finished_scenes(single_root):
    root, _ = single_root
    stats = make_dataset(DatasetSpec(kind="single", n=N + 1, seed=3), root, workers=1, progress=False)
    assert sum(not s.skipped for s in stats) == 1


def test_bad_input_one_line_errors(tmp_path, capsys):
    def err(argv):
        assert main(["make-dataset", *argv]) == 2
        msg = capsys.readouterr().err.strip()
        assert msg.startswith("error: ") and "\n" not in msg
        return msg

    out = str(tmp_path / "d")
    assert "unknown --kind" in err(["--kind", "pile", "--n", "2", "--out", out, "--no-progress"])
    assert "--n must be at least 1" in err(["--kind", "single", "--n", "0", "--out", out, "--no-progress"])
    other = tmp_path / "other"
    other.mkdir()
    (other / "pcd0100r.png").write_bytes(b"x")
    assert "holds another dataset" in err(["--kind", "single", "--n", "1", "--out", str(other), "--no-progress"])
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / MANIFEST).write_text(json.dumps({**DatasetSpec(kind="clutter").manifest()}))
    assert "holds another dataset" in err(["--kind", "single", "--n", "1", "--out", str(mine), "--no-progress"])
    if os.geteuid() != 0:   # root can write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        assert "not writable" in err(["--kind", "single", "--n", "1", "--out", str(ro), "--no-progress"])
    f = tmp_path / "file"
    f.write_text("")
    assert "not a folder" in err(["--kind", "single", "--n", "1", "--out", str(f), "--no-progress"])
    assert "--hands must be within 0-1" in err(["--kind", "clutter", "--n", "1", "--out", out, "--hands", "1.5"])
    assert "--hands must be within 0-1" in err(["--kind", "clutter", "--n", "1", "--out", out, "--hands", "-0.1"])
    assert "use one" in err(["--kind", "clutter", "--n", "1", "--out", out, "--hands", "0.5", "--hand-prob", "0.5"])


def test_not_writable_folder_is_an_error(tmp_path, monkeypatch):
    from qfaap.sim._bullet import SimError
    from qfaap.sim.dataset import prepare_out_dir

    target = tmp_path / "locked"
    target.mkdir()

    def deny(self, *a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(type(target), "write_bytes", deny)
    with pytest.raises(SimError, match="not writable"):
        prepare_out_dir(target, DatasetSpec())


def test_cli_one_scene_with_preview_and_physics(tmp_path, capsys):
    out = tmp_path / "one"
    assert main(["make-dataset", "--kind", "single", "--n", "1", "--out", str(out), "--seed", "1",
                 "--verify-physics", "--preview", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "physics check:" in text and (out / "preview.png").is_file()
    import cv2
    img = cv2.imread(str(out / "preview.png"))
    assert img.shape == (448, 1344, 3)


@pytest.mark.slow
def test_scenes_do_not_depend_on_workers(single_root, tmp_path):
    root, _ = single_root
    other = tmp_path / "again"
    make_dataset(DatasetSpec(kind="single", n=2, seed=3), other, workers=1, progress=False)
    for i in range(2):
        name = f"00/pcd{i:04d}cpos.txt"
        assert (other / name).read_text() == (root / name).read_text()


def test_hand_scenes_write_masks_and_labels_avoid_the_hand(tmp_path):
    import cv2
    from qfaap.grasp import rects_to_corners
    out = tmp_path / "hands"
    stats = make_dataset(DatasetSpec(kind="single", n=2, seed=5, hand_prob=1.0), out, progress=False)
    for s in stats:
        mask = cv2.imread(str(out / "00" / f"pcd{s.index:04d}hand.png"), cv2.IMREAD_UNCHANGED) > 0
        assert mask.any()
        rects = read_corner_rects(out / "00" / f"pcd{s.index:04d}cpos.txt", round_vertices=False)
        for cs in rects_to_corners(rects):
            for a, b in ((1, 2), (3, 0)):
                mid = np.round((cs[a] + cs[b]) / 2).astype(int)
                assert not mask[mid[1], mid[0]]


def _footprint(rect, shape) -> np.ndarray:
    """The pixels a rectangle covers, drawn by OpenCV from its corners (independent of qfaap.grasp)."""
    import cv2
    from qfaap.grasp import rects_to_corners

    img = np.zeros(shape, np.uint8)
    cv2.fillPoly(img, [np.round(rects_to_corners(rect)[0] * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
    return img.astype(bool)


@pytest.mark.slow
def test_hands_scenes_label_only_what_the_hand_does_not_touch(tmp_path):
    from qfaap.sim._bullet import min_distance
    from qfaap.sim.dataset import prepare_out_dir, render_scene, write_scene
    from qfaap.sim.scene import Scene

    spec = DatasetSpec(kind="clutter", n=3, seed=4, hands=1.0)
    out = prepare_out_dir(tmp_path / "hands", spec)
    touched_seen = labelled = 0
    for i in range(spec.n):
        with Scene(size=spec.size) as sc:
            sample = render_scene(sc, spec, i)
            assert sample.hand_mask is not None and sample.hand_mask.any()
            (hand_body,) = np.unique(sample.seg[sample.hand_mask])
            # the simulator's own answer: every object within 1 cm of the hand body
            touched = [b for b in sc.object_bodies() if min_distance(sc.client, int(hand_body), b, 0.02) <= 0.01]
        assert touched, f"scene {i}: the hand touches nothing"
        forbidden = sample.hand_mask | np.isin(sample.seg, touched)
        touched_seen += sum(bool((sample.seg == b).any()) for b in touched)
        write_scene(out, spec, i, sample)
        seq, name = ocid_location(i)
        rects = read_corner_rects(out / seq / "Annotations" / (name[:-4] + ".txt"), round_vertices=False)
        assert len(rects) == len(sample.all_rects())
        for r in rects:
            col, row = int(round(r[0])), int(round(r[1]))
            assert sample.seg[row, col] not in (*touched, hand_body), (i, r)
            assert not (_footprint(r, forbidden.shape) & forbidden).any(), (i, r)
        assert all(not len(sample.rects.get(b, ())) for b in touched)
        labelled += len(rects)
    assert touched_seen >= spec.n and labelled > 0

    # --hand-prob: the same hand, but the object it touches keeps labels (only the hand is avoided)
    with Scene(size=spec.size) as sc:
        old = render_scene(sc, DatasetSpec(kind="clutter", n=1, seed=4, hand_prob=1.0), 0)
    with Scene(size=spec.size) as sc:
        new = render_scene(sc, spec, 0)
    np.testing.assert_array_equal(old.hand_mask, new.hand_mask)
    assert any(len(old.rects.get(b, ())) for b in new.touched)


@pytest.mark.slow
def test_cli_summary_of_a_scene_that_keeps_no_labelled_object(tmp_path, capsys):
    # At 96 px every object of scene 0 of seed 1000 (novel objects) is too small to label and is pruned;
    # the summary used to take the mean of no rectangle counts and crash after writing the scene.
    out = tmp_path / "tiny"
    assert main(["make-dataset", "--kind", "clutter", "--n", "1", "--seed", "1000", "--size", "96", "--objects",
                 "novel", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "1 scenes written" in printed and "no labelled object in these scenes" in printed
    ann = list(out.glob("**/Annotations/*.txt"))
    assert len(ann) == 1 and ann[0].read_text().strip() == ""
