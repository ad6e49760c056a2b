"""One definition of the settings several commands share: the policy's (PolicyConfig) and device/precision/split."""

from __future__ import annotations

import dataclasses
import typing

import pytest

from qfaap.attack.config import AQPConfig
from qfaap.attack.evaluate import EvalConfig
from qfaap.config import DEFAULT_SPLIT, load_config
from qfaap.policy.config import POLICY_FIELDS, PolicyConfig, PolicyError, policy_field, policy_settings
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
              "crop": "center", "fx": 612.0, "every": 1, "max_frames": 0}
    for cls, expected in ((SimTrialsConfig, sim), (RunFramesConfig, frames)):
        have = {n: _default(f) for n, f in _fields(cls).items()}
        assert {k: have.get(k, "MISSING") for k in expected} == expected, cls.__name__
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
