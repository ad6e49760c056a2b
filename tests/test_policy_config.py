"""One definition of the settings several commands share: the policy's (PolicyConfig) and device/precision/split."""

from __future__ import annotations

import dataclasses
import math
import types
import typing

import numpy as np
import pytest

from qfaap.attack.config import AQPConfig
from qfaap.attack.evaluate import EvalConfig
from qfaap.config import DEFAULT_SPLIT, load_config
from qfaap.policy.config import _RULES, POLICY_FIELDS, PolicyConfig, PolicyError, policy_field, policy_settings
from qfaap.policy.frames import RunFramesConfig, policy_config_of
from qfaap.quickstart import QuickstartConfig
from qfaap.training.config import TrainConfig
from qfaap.trials.config import SimTrialsConfig


def _fields(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls)}


def _default(f: dataclasses.Field):
    return f.default_factory() if f.default is dataclasses.MISSING else f.default


@pytest.mark.parametrize("cls", [SimTrialsConfig, RunFramesConfig])
def test_policy_settings_of_a_command_are_policy_configs(cls):
    policy, own = _fields(PolicyConfig), _fields(cls)
    hints, policy_hints = typing.get_type_hints(cls), typing.get_type_hints(PolicyConfig)
    shared = [n for n in own if n in policy]
    assert "min_object_height_mm" in shared and "precision" in shared
    for name in shared:
        assert own[name].metadata["help"] == policy[name].metadata["help"], name
        assert hints[name] == policy_hints[name], name
        if (cls, name) != (SimTrialsConfig, "grasp_depth"):
            assert _default(own[name]) == _default(policy[name]), name
    # the values a command runs the policy with are its own
    cfg = cls(pqgd_iters=2, min_object_height_mm=4.0, safety_margin_px=3)
    built = PolicyConfig(**policy_settings(cfg))
    assert (built.pqgd_iters, built.min_object_height_mm, built.safety_margin_px) == (2, 4.0, 3)


def test_every_existing_flag_and_default_stays():
    # the settings (and their defaults) before the policy fields were shared, typed out by hand
    sim = {"pqgd_iters": 5, "safety_margin_px": 0, "min_quality": 0.2, "grasp_depth": 0.015, "clearance_mm": 0.0,
           "candidates": 20, "candidate_spacing_px": 10, "adjacent_height_mm": 5.0, "adjacent_jump_mm": 8.0,
           "adjacent_touch_mm": 15.0, "min_object_height_mm": 0.0, "threads": 1, "device": "auto",
           "precision": "auto", "checkpoint": "", "patch": None}
    frames = {"pqgd_iters": 5, "safety_margin_px": 0, "min_quality": 0.2, "clearance_mm": 0.0, "candidates": 20,
              "clearance_depth_m": None, "device": "auto", "precision": "auto", "checkpoint": "", "patch": None,
              "crop": "center", "fx": None, "every": 1, "max_frames": 0}
    for cls, expected in ((SimTrialsConfig, sim), (RunFramesConfig, frames)):
        have = {n: _default(f) for n, f in _fields(cls).items()}
        assert {k: have.get(k, "MISSING") for k in expected} == expected, cls.__name__
    # fx became optional so that --intrinsics can supply it; with neither, the camera is still 612 px
    from qfaap.policy.frames import frame_intrinsics
    assert frame_intrinsics(640, 480, fx=RunFramesConfig().fx).fx == 612.0
    # run-frames' policy ran with PolicyConfig's own grasp depth (1 cm), and still does
    assert policy_config_of(RunFramesConfig()).grasp_depth == PolicyConfig().grasp_depth == 0.01


def test_min_object_height_reaches_run_frames(tmp_path):
    (tmp_path / "rf.yaml").write_text("min_object_height_mm: 6\nadjacent_touch_mm: 9\n")
    cfg = load_config(RunFramesConfig, tmp_path / "rf.yaml")
    policy = policy_config_of(cfg)
    assert (policy.min_object_height_mm, policy.adjacent_touch_mm) == (6.0, 9.0)
    with pytest.raises(PolicyError, match="min_object_height_mm must be >= 0"):
        policy_config_of(RunFramesConfig(min_object_height_mm=-1.0))


def test_run_frames_refuses_a_table_height_without_depth(tmp_path, capsys):
    from qfaap.cli import main

    frames = tmp_path / "frames"
    frames.mkdir()
    assert main(["run-frames", "--checkpoint", str(tmp_path / "m.pt"), "--input", str(frames), "--out",
                 str(tmp_path / "o"), "--min-object-height-mm", "5", "--methods", "original"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--min-object-height-mm fits the table plane" in err[0] and "--depth" in err[0]


def test_policy_field_names_a_missing_setting():
    with pytest.raises(KeyError, match="no field 'pqgd_itres'"):
        policy_field("pqgd_itres")
    assert POLICY_FIELDS[0] == "pqgd_iters" and POLICY_FIELDS[-1] == "precision"


def test_sim_trials_run_identity_is_unchanged():
    from qfaap.trials.session import _policy_settings

    # what run.json recorded before the fields were shared: the first four always, the rest when not default
    assert _policy_settings(SimTrialsConfig()) == {"pqgd_iters": 5, "safety_margin_px": 0, "min_quality": 0.2,
                                                   "grasp_depth": 0.015}
    assert _policy_settings(SimTrialsConfig(clearance_mm=10.0, min_object_height_mm=3.0)) == {
        "pqgd_iters": 5, "safety_margin_px": 0, "min_quality": 0.2, "grasp_depth": 0.015, "clearance_mm": 10.0,
        "min_object_height_mm": 3.0}


def test_device_precision_and_split_are_defined_once():
    configs = [TrainConfig, AQPConfig, EvalConfig, SimTrialsConfig, RunFramesConfig, QuickstartConfig]
    for name in ("device", "precision"):
        defaults = {cls.__name__: _default(_fields(cls)[name]) for cls in configs}
        assert set(defaults.values()) == {"auto"}, (name, defaults)
    helps = {_fields(cls)["precision"].metadata["help"] for cls in configs}
    assert len(helps) == 1
    train = TrainConfig()
    assert {k: getattr(train, k) for k in DEFAULT_SPLIT} == {"split_mode": "image", "split_ratio": 0.9,
                                                             "split_seed": 123}
    for cls in (AQPConfig, EvalConfig):   # None: the checkpoint's split, else DEFAULT_SPLIT's (in the help)
        f = _fields(cls)
        assert all(_default(f[k]) is None for k in DEFAULT_SPLIT)
        assert f["split_seed"].metadata["help"].endswith("else 123)")
    threads = {cls.__name__: _fields(cls)["threads"].metadata["help"] for cls in (AQPConfig, EvalConfig)}
    assert len(set(threads.values())) == 1


# --------------------------------------------------------------------------- every numeric setting is validated

NAN, INF = math.nan, math.inf
#: per numeric field of PolicyConfig: values PolicyConfig must refuse
BAD = {
    "pqgd_iters": [-1, 1.5, True, "5"],
    "pqgd_step": [0, 0.0, -0.008, NAN, INF, "0.008", True],
    "pqgd_eps": [-1e-6, NAN, INF],
    "safety_margin_px": [-1, 2.5, NAN],
    "min_quality": [NAN, INF, "0.2"],
    "depth_window": [0, -3, 5.0],
    "grasp_depth": [-0.001, NAN, INF, -INF],
    "min_tcp_height": [NAN, INF, -INF, "0.1"],
    "stroke_scale": [0, -1.0, NAN, INF],
    "stroke_offset": [NAN, INF, -INF],
    "max_stroke": [0, 0.0, -0.084, NAN, INF],
    "noise_seed": [-1, 0.5, None],
    "clearance_mm": [-1.0, NAN, INF],
    "candidates": [0, 2.0, False],
    "candidate_spacing_px": [0, 1.5],
    "clearance_depth_m": [0.0, -0.5, NAN, INF],
    "adjacent_height_mm": [-1.0, NAN, INF],
    "adjacent_jump_mm": [-2.0, NAN, INF],
    "adjacent_touch_mm": [-0.5, NAN, INF],
    "min_object_height_mm": [-1.0, NAN, INF],
    "safeguard_clearance_mm": [-0.5, NAN, INF],
    "safeguard_object_height_mm": [-1.0, NAN],
    "safeguard_touch_mm": [-1.0, NAN, INF],
    "safeguard_gap_mm": [-0.1, NAN, INF],
    "check_margin_mm": [-3.0, NAN, INF, "3"],
    "hand_beyond_view_mm": [-1.0, NAN, INF, "50"],
    "scene_share": [-0.1, NAN, INF],
    "search_limit": [-1, 2.5, True],
}
#: values on (or just inside) each bound, and the other kinds of value a field takes: all valid
GOOD = {
    "pqgd_iters": [0, 1],
    "pqgd_step": [1e-9, 1],
    "pqgd_eps": [0, 0.0],
    "safety_margin_px": [0],
    "min_quality": [-INF, -1e9, 0.0, 1],
    "depth_window": [1],
    "grasp_depth": [0, 0.0, np.float64(0.02)],
    "min_tcp_height": [None, -0.5, 0.0, 1],
    "stroke_scale": [1e-6, 2],
    "stroke_offset": [-0.01, 0, 0.0],
    "max_stroke": [1e-3, 1],
    "noise_seed": [0, 2 ** 40],
    "clearance_mm": [0, 0.0],
    "candidates": [1],
    "candidate_spacing_px": [1],
    "clearance_depth_m": [None, 1e-3],
    "adjacent_height_mm": [0, 0.0],
    "adjacent_jump_mm": [0.0],
    "adjacent_touch_mm": [0.0],
    "min_object_height_mm": [0, 0.0],
    "safeguard_clearance_mm": [0, 10.0],
    "safeguard_object_height_mm": [0.0, 5],
    "safeguard_touch_mm": [0, 15.0],
    "safeguard_gap_mm": [0.0, 10],
    "check_margin_mm": [0, 3.0],
    "hand_beyond_view_mm": [0, 50.0],
    "scene_share": [0.0, 1.0],
    "search_limit": [0, 1, 4096],
}


def _numeric_fields() -> set[str]:
    def numeric(t) -> bool:
        return t in (int, float) or (isinstance(t, types.UnionType) and set(typing.get_args(t)) == {float, type(None)})

    return {n for n, t in typing.get_type_hints(PolicyConfig).items() if numeric(t)}


def test_every_numeric_field_has_a_rule_and_bad_values():
    assert set(_RULES) == _numeric_fields() == set(BAD) == set(GOOD)


def test_the_default_config_is_valid():
    cfg = PolicyConfig()
    for name in _RULES:   # and every default keeps its rule when given explicitly
        assert PolicyConfig(**{name: getattr(cfg, name)}) == cfg


@pytest.mark.parametrize("name, value", [(n, v) for n, vs in BAD.items() for v in vs],
                         ids=[f"{n}={v!r}" for n, vs in BAD.items() for v in vs])
def test_a_bad_numeric_setting_is_a_one_line_error_naming_it(name, value):
    with pytest.raises(PolicyError) as err:
        PolicyConfig(**{name: value})
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{name} must be ") and msg.endswith(f", got {value!r}")


@pytest.mark.parametrize("name, value", [(n, v) for n, vs in GOOD.items() for v in vs],
                         ids=[f"{n}={v!r}" for n, vs in GOOD.items() for v in vs])
def test_a_boundary_value_stays_valid(name, value):
    assert getattr(PolicyConfig(**{name: value}), name) == value


def test_the_rules_read_as_before():
    # the wording that commands' errors and other tests match
    for kw, text in [({"pqgd_iters": -1}, "pqgd_iters must be an integer >= 0, got -1"),
                     ({"candidates": 0}, "candidates must be an integer >= 1, got 0"),
                     ({"candidate_spacing_px": 0}, "candidate_spacing_px must be >= 1"),
                     ({"clearance_mm": -1.0}, "clearance_mm must be >= 0"),
                     ({"clearance_depth_m": 0.0}, "clearance_depth_m must be > 0"),
                     ({"min_object_height_mm": -1.0}, "min_object_height_mm must be >= 0"),
                     ({"pqgd_step": 0.0}, "pqgd_step must be > 0 and finite, got 0.0"),
                     ({"grasp_depth": NAN}, "grasp_depth must be >= 0 and finite"),
                     ({"stroke_offset": INF}, "stroke_offset must be finite, got inf"),
                     ({"min_tcp_height": NAN}, "min_tcp_height must be finite when set, got nan")]:
        with pytest.raises(PolicyError) as err:
            PolicyConfig(**kw)
        assert text in str(err.value), (kw, str(err.value))
