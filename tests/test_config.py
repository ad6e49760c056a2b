import argparse
from dataclasses import dataclass, field
from typing import Literal, Optional

import pytest

from qfaap.config import add_config_args, config_from_args, config_to_yaml, load_config
from qfaap.errors import ConfigError


@dataclass
class Demo:
    lr: float = 1e-3
    epochs: int = 50
    model: str = "grconvnet"
    modality: Literal["rgb", "depth", "rgbd"] = "rgbd"
    augment: bool = True
    root: Optional[str] = None
    iters: list[int] = field(default_factory=lambda: [1])


def _parse(argv):
    p = argparse.ArgumentParser()
    add_config_args(p, Demo)
    return p.parse_args(argv)


def test_defaults_file_and_flags_in_order(tmp_path):
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("lr: 0.01\nepochs: 3\nmodality: rgb\n")
    cfg = config_from_args(Demo, _parse(["--config", str(cfg_file), "--epochs", "7", "--no-augment",
                                         "--iters", "1", "5"]))
    assert (cfg.lr, cfg.epochs, cfg.modality, cfg.augment, cfg.iters) == (0.01, 7, "rgb", False, [1, 5])
    assert cfg.model == "grconvnet"
    assert load_config(Demo, None).epochs == 50


def test_unknown_key_lists_valid_ones(tmp_path):
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("learning_rate: 0.1\n")
    with pytest.raises(ConfigError, match=r"unknown key\(s\) learning_rate; valid keys: lr, epochs, model"):
        load_config(Demo, cfg_file)


def test_type_errors_name_the_key(tmp_path):
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("epochs: many\n")
    with pytest.raises(ConfigError, match="'epochs' must be an integer"):
        load_config(Demo, cfg_file)
    cfg_file.write_text("modality: rgbx\n")
    with pytest.raises(ConfigError, match="'modality' = 'rgbx' is not one of rgb, depth, rgbd"):
        load_config(Demo, cfg_file)
    cfg_file.write_text("- a list\n")
    with pytest.raises(ConfigError, match="must hold a mapping"):
        load_config(Demo, cfg_file)
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(Demo, tmp_path / "nope.yaml")


def test_yaml_is_safe_loaded(tmp_path):
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("model: !!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(Demo, cfg_file)


def test_resolved_yaml_round_trips(tmp_path):
    cfg = load_config(Demo, None, {"epochs": 2})
    (tmp_path / "r.yaml").write_text(config_to_yaml(cfg))
    assert load_config(Demo, tmp_path / "r.yaml") == cfg
