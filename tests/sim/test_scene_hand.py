
import numpy as np
import pytest

from qfaap.sim._bullet import SimError
from qfaap.sim.hand import POSTURES, place_hand
from qfaap.sim.scene import STREAM_HAND, Scene, check_object_id, object_split, rng_for, trial_objects
from qfaap.errors import ConfigError
from qfaap.sim.segment import SkinSegmenter, check_segmenter, create_segmenter, make_segmenter


def test_split_is_fixed_and_disjoint():
    train, novel = set(object_split("train")), set(object_split("novel"))
    assert not train & novel and len(train) + len(novel) == len(object_split("all"))
    assert 0.15 < len(novel) / (len(train) + len(novel)) < 0.25
    trial = trial_objects()
    assert len(trial) == 20 and set(trial) <= novel
    assert object_split("novel") == sorted(novel)


def test_object_id_errors():
    with pytest.raises(SimError, match="unknown object id"):
        check_object_id("rnd1234")
    nov = object_split("novel")[0]
    with pytest.raises(SimError, match="not in the train split"):
        check_object_id(nov, "train")
    with Scene(size=32) as sc, pytest.raises(SimError, match="not in the train split"):
        sc.build("single", 0, 0, split="train", object_ids=[nov])


def _poses(sc):
    return [np.round(sc.client.getBasePositionAndOrientation(b)[0], 6).tolist() for b in sc.object_bodies()]


def test_layouts_are_reproducible_and_settled():
    with Scene(size=32) as a, Scene(size=32) as b:
        a.build("pair", 5, 3)
        a.build("pair", 5, 4)
        b.build("pair", 5, 4)
        assert [o.object_id for o in a.objects] == [o.object_id for o in b.objects]
        assert _poses(a) == _poses(b)
        for body in a.object_bodies():
            v, w = a.client.getBaseVelocity(body)
            assert np.linalg.norm(v) < 0.01
        with pytest.raises(SimError, match="unknown layout"):
            a.build("tower", 0, 0)


@pytest.fixture(scope="module")
def clutter_with_hand():
    sc = Scene(size=224)
    sc.build("clutter", 1, 0)
    target = sc.objects[0]
    hand = place_hand(sc, target, rng_for(1, 0, STREAM_HAND))
    yield sc, target, hand
    sc.close()


def test_clutter_has_ten_objects(clutter_with_hand):
    sc, _, _ = clutter_with_hand
    assert len(sc.objects) == 10


def test_hand_touches_object_not_table(clutter_with_hand):
    sc, target, hand = clutter_with_hand
    d = hand.distance_to(target.body)
    assert 0.0 <= d <= 0.0101
    assert hand.distance_to(sc.table, 0.05) > 0.0           # no contact with the table
    for b in sc.object_bodies():                             # penetrates nothing
        assert hand.distance_to(b) >= -1e-4
    assert target.body in hand.adjacent


@pytest.mark.parametrize("posture", POSTURES)
def test_every_posture_places(posture):
    with Scene(size=32) as sc:
        sc.build("single", 2, 0)
        h = place_hand(sc, sc.objects[0].object_id, np.random.default_rng(7), posture=posture)
        assert h.posture == posture and 0.0 <= h.contact_distance <= 0.0101
        assert sc.client.getNumJoints(h.body) == 16           # 15 phalanges + forearm


def test_hand_mask_matches_hand_pixels(clutter_with_hand):
    sc, _, hand = clutter_with_hand
    with_hand = sc.render()
    mask = hand.mask(with_hand)
    assert mask.sum() > 500
    assert len(np.unique(with_hand.seg_link[mask])) >= 3        # several segments are visible
    np.testing.assert_array_equal(create_segmenter("sim", hand_bodies=hand.body).segment(with_hand.rgb, seg=with_hand.seg), mask)
    # the pixels that change when the hand is hidden are exactly the mask
    pose = sc.client.getBasePositionAndOrientation(hand.body)
    sc.client.resetBasePositionAndOrientation(hand.body, [0, 0, -3], [0, 0, 0, 1])
    without = sc.render()
    sc.client.resetBasePositionAndOrientation(hand.body, *pose)
    changed = (without.seg != with_hand.seg)
    assert (changed == mask).mean() > 0.999


def test_robot_hand_contact_is_detected_and_hand_is_a_ghost():
    with Scene(size=32, with_robot=True) as sc:
        sc.build("single", 3, 0)
        hand = place_hand(sc, sc.objects[0], np.random.default_rng(3), posture="open")
        c = sc.client
        # put the palm between the fingers of the gripper
        tcp = sc.robot.tcp_pose()[:3, 3]
        c.resetBasePositionAndOrientation(hand.body, (tcp + [0, 0, 0.03]).tolist(), [0, 0, 0, 1])
        assert sc.robot.hand_contacts(hand.body)
        c.performCollisionDetection()
        assert not c.getContactPoints(sc.robot.body, hand.body)     # filtered: never pushes the arm


def test_segmenters():
    rgb = np.zeros((64, 64, 3), np.uint8)
    rgb[...] = (60, 110, 160)                 # bluish table
    rgb[20:40, 10:50] = (224, 172, 140)       # a skin-coloured patch
    m = create_segmenter("skin").segment(rgb)
    assert m[25:35, 15:45].all() and not m[:15].any()
    with pytest.raises(SimError, match="segmentation buffer"):
        create_segmenter("sim", hand_bodies=3).segment(rgb)
    with pytest.raises(SimError, match="unknown hand segmenter"):
        create_segmenter("deep")


def test_a_commands_segmenter_is_checked_and_built_in_one_place(tmp_path):
    # sim-trials (sim, skin, onnx) and run-frames (skin, onnx: real frames have no segmentation buffer)
    assert check_segmenter("sim") == "sim" and make_segmenter("sim") is None   # the caller's ground truth
    assert isinstance(make_segmenter("skin"), SkinSegmenter)
    cases = [(("deep",), {}, "unknown hand segmenter 'deep'; use sim, skin or onnx"),
             (("sim",), {"kinds": ("skin", "onnx")}, "unknown hand segmenter 'sim'; use skin or onnx"),
             (("onnx",), {}, "--segmenter onnx needs --onnx-model MODEL.onnx"),
             (("onnx", tmp_path / "m.onnx"), {}, "ONNX hand-segmentation model not found")]
    for args, kw, why in cases:
        for fn in (check_segmenter, make_segmenter):
            with pytest.raises(ConfigError) as exc:
                fn(*args, **kw)
            assert why in str(exc.value) and "\n" not in str(exc.value)


def test_onnx_segmenter_needs_onnxruntime_or_a_model(tmp_path):
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        with pytest.raises(SimError, match="pip install 'qfaap\\[onnx\\]'"):
            create_segmenter("onnx", model_path=tmp_path / "m.onnx")
    else:
        with pytest.raises(SimError, match="ONNX model not found"):
            create_segmenter("onnx", model_path=tmp_path / "m.onnx")


def test_hand_enters_from_the_image_border(clutter_with_hand):
    sc, _, hand = clutter_with_hand
    m = hand.mask(sc.render())
    assert m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any()


def test_named_objects_load_and_settle():
    from qfaap.sim.scene import TABLE_TOP, catalogue
    named = [i for i in catalogue() if not i.startswith("rnd")]
    with Scene(size=32) as sc:
        for k, oid in enumerate(named):
            sc.build("single", 0, k, split="all", object_ids=[oid])
            (obj,) = sc.objects
            assert obj.object_id == oid
            lo, hi = (np.array(v) for v in sc.client.getAABB(obj.body))
            assert 0.03 < max(hi - lo) < 0.11 and lo[2] > TABLE_TOP - 0.015   # AABBs carry a margin


def test_grasp_through_the_hand_reports_contacts():
    from qfaap.sim.scene import TABLE_TOP
    with Scene(size=32, with_robot=True) as sc:
        sc.build("single", 4, 0)
        target = sc.objects[0]
        hand = place_hand(sc, target, np.random.default_rng(11), posture="open")
        c = sc.client
        hand_pos = np.array(c.getBasePositionAndOrientation(hand.body)[0])
        before = c.getBasePositionAndOrientation(hand.body)
        # aim the grasp at the palm: the gripper must pass through the hand
        res = sc.robot.execute_grasp([hand_pos[0], hand_pos[1], TABLE_TOP + 0.02], 0.0, 0.08, target.body,
                                     hand_body=hand.body)
        assert res.reached and res.contacts and res.min_hand_distance < 0
        assert {k["robot_link"] for k in res.contacts} & {"left_finger", "right_finger", "left_outer_knuckle",
                                                          "right_outer_knuckle", "left_inner_knuckle",
                                                          "right_inner_knuckle", "xarm_gripper_base_link"}
        assert c.getBasePositionAndOrientation(hand.body) == before        # static ghost: never pushed
        tcp = sc.robot.tcp_pose()[:3, 3]
        assert abs(tcp[2] - (TABLE_TOP + 0.12)) < 0.01                      # the arm was not blocked


def test_skin_segmenter_finds_the_sim_hand():
    """The figure docs/sim-trials.md quotes: measured here, median IoU 0.974 and lowest 0.79 over these 12 hands."""
    skin = create_segmenter("skin")
    ious = []
    with Scene(size=224) as sc:
        for idx in range(12):
            sc.build("pair", 0, idx)
            hand = place_hand(sc, sc.objects[0], rng_for(0, idx, STREAM_HAND))
            frame = sc.render()
            gt, m = hand.mask(frame), skin.segment(frame.rgb)
            ious.append((gt & m).sum() / max(1, (gt | m).sum()))
            hand.remove()
    assert np.median(ious) == pytest.approx(0.974, abs=0.015)
    assert min(ious) > 0.75
