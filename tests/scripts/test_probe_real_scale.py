"""scripts/probe_real_scale.py: the window around the blocks, what a grasp centre lands on, the counts."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import load_script, write_tiny_assets


def _truth(rh, shape=(480, 640)):
    blue, green, person = (np.zeros(shape, bool) for _ in range(3))
    blue[100:120, 500:520] = True        # held
    green[140:160, 560:580] = True       # free
    person[300:, :200] = True
    return rh.Truth(p3d=np.full((21, 3), np.nan), hand=person, arm=person, person=person,
                    arm_points=np.zeros((0, 3)), blocks={"blue": blue, "green": green},
                    held={"blue": True, "green": False})


def test_the_window_is_centred_on_the_blocks_and_stays_inside_the_frame():
    probe = load_script("probe_real_scale")
    truth = _truth(probe.rh)
    assert probe.block_window(truth, 640, 480, probe.WHOLE) == (0, 0, 640, 480)
    x, y, w, h = probe.block_window(truth, 640, 480, 100)
    assert (w, h) == (100, 100) and abs(x + 50 - 540) <= 1 and abs(y + 50 - 130) <= 1   # the blocks' centre
    x, y, w, h = probe.block_window(truth, 640, 480, 448)     # pushed left of the right edge
    assert (w, h) == (448, 448) and x + w == 640 and y == 0
    assert probe.block_window(truth, 640, 480, 1000)[2:] == (480, 480)     # at most the frame's height


def test_a_grasp_centre_is_judged_by_the_frame_truth():
    probe = load_script("probe_real_scale")
    truth = _truth(probe.rh)
    assert probe.place_of(510, 110, truth) == "held block"
    assert probe.place_of(558, 150, truth) == "free block"       # within 3 px of it
    assert probe.place_of(50, 400, truth) == "hand or arm"
    assert probe.place_of(320, 240, truth) == "elsewhere"


def test_the_probe_counts_every_frame_once_per_window_and_model(real_samples, tmp_path, capsys):
    data = real_samples / "dexycb-dev"
    if not data.is_dir():
        pytest.skip(f"{data} not available")
    probe = load_script("probe_real_scale")
    ckpt, _ = write_tiny_assets(tmp_path, input_size=48)
    assert probe.main(["--data", str(data), "--checkpoint", str(ckpt), "--windows", "0", "224"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| ") and str(ckpt) in ln]
    assert [ln.split(" | ")[0] for ln in lines] == ["| whole frame", "| 224 px"]
    for ln in lines:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        assert int(cells[2]) == 5 and sum(int(c) for c in cells[3:]) == 5
