"""``--compile`` (qfaap.runtime.compile): off by default everywhere, the compiled network equals the eager one,
checkpoints keep the plain weights, and a machine that cannot compile is one line.

Compiling takes seconds per graph on 2 cores, so the compiled tests share one compiled model and are slow-marked.
"""

from __future__ import annotations

import csv
import dataclasses

import pytest
import torch

from qfaap.attack.config import AQPConfig
from qfaap.attack.evaluate import EvalConfig
from qfaap.errors import ConfigError
from qfaap.policy.config import PolicyConfig
from qfaap.policy.frames import RunFramesConfig
from qfaap.runtime.compile import COMPILE_HELP, compile_network, is_compiled
from qfaap.training.config import TrainConfig
from qfaap.trials.config import SimTrialsConfig

S = 24
CONFIGS = [TrainConfig, AQPConfig, EvalConfig, PolicyConfig, SimTrialsConfig, RunFramesConfig]
COMMANDS = ["train-model", "optimize-aqp", "eval", "sim-trials", "run-frames"]


def _tiny_model():
    from qfaap.models import create_model

    torch.manual_seed(0)
    return create_model("ggcnn", 3, channel_size=8, input_size=S).eval().to(memory_format=torch.channels_last)


def _inputs(batch: int = 2):
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(batch, 3, S, S, generator=g).contiguous(memory_format=torch.channels_last)
    mask = torch.zeros(batch, 1, S, S, dtype=torch.bool)
    mask[:, :, 6:18, 4:16] = True
    return rgb, mask


# --------------------------------------------------------------------------- no compilation


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_the_flag_is_off_by_default_with_one_help(cls):
    f = {f.name: f for f in dataclasses.fields(cls)}["compile"]
    assert f.default is False and cls().compile is False
    assert f.metadata["help"] == COMPILE_HELP and "opt-in" in COMPILE_HELP


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_takes_compile_and_no_compile(command):
    from qfaap.cli import build_parser

    parser = build_parser()
    assert parser.parse_args([command, "--compile"]).compile is True
    assert parser.parse_args([command, "--no-compile"]).compile is False
    assert not hasattr(parser.parse_args([command]), "compile")   # unset: the config's default (off) holds


def test_the_policy_commands_hand_it_to_the_policy():
    from qfaap.policy.frames import policy_config_of
    from qfaap.trials.session import _policy_settings

    assert policy_config_of(RunFramesConfig(compile=True)).compile is True
    assert PolicyConfig(**_policy_settings(SimTrialsConfig(compile=True))).compile is True
    assert "compile" not in _policy_settings(SimTrialsConfig())   # off: run.json of a default run unchanged


def test_off_returns_the_model_itself_and_compiling_twice_is_once():
    model = _tiny_model()
    assert compile_network(model, False) is model and not is_compiled(model)
    compiled = compile_network(model, True)   # lazy: nothing compiles before the first call
    assert is_compiled(compiled) and compiled is not model
    assert compile_network(compiled, True) is compiled


def test_compiled_model_keeps_the_grasp_model_attributes_and_plain_checkpoint_keys(tmp_path):
    from qfaap.models.checkpoint import load_checkpoint, save_checkpoint, unwrap_model

    model = _tiny_model()
    compiled = compile_network(model, True)
    for name in ("modality", "input_size", "model_name", "in_channels", "model_kwargs"):
        assert getattr(compiled, name) == getattr(model, name), name
    assert compiled.preprocess.__self__ is model and compiled.check_size.__self__ is model
    with pytest.raises(ValueError):
        compiled.check_size(S + 1, S)
    assert unwrap_model(compiled) is model
    assert all(k.startswith("_orig_mod.") for k in compiled.state_dict())   # what a naive save would write
    save_checkpoint(tmp_path / "m.pt", compiled)
    keys = torch.load(tmp_path / "m.pt", weights_only=True)["state_dict"].keys()
    assert set(keys) == set(model.state_dict()) and not any("_orig_mod" in k for k in keys)
    load_checkpoint(tmp_path / "m.pt")


def test_the_attack_and_the_policy_load_compiled_only_when_asked(tmp_path):
    from qfaap.attack.scoring import load_attack_model
    from qfaap.models.checkpoint import save_checkpoint
    from qfaap.policy.grasp_policy import QfaapPolicy

    ckpt = save_checkpoint(tmp_path / "m.pt", _tiny_model())
    cpu = torch.device("cpu")
    assert not is_compiled(load_attack_model(str(ckpt), cpu)[0])
    model, _ = load_attack_model(str(ckpt), cpu, compile=True)
    assert is_compiled(model) and model.modality == "rgb" and model.input_size == S
    assert not is_compiled(QfaapPolicy(_tiny_model()).model)
    policy = QfaapPolicy(_tiny_model(), cfg=PolicyConfig(compile=True))
    assert is_compiled(policy.model) and policy.modality == "rgb" and policy.model.input_size == S


def test_a_machine_that_cannot_compile_is_a_one_line_config_error(monkeypatch):
    import torch._inductor.cpp_builder as cpp_builder

    def no_compiler():
        raise RuntimeError("No working C++ compiler found in torch._inductor.config.cpp.cxx: (None, 'g++')\nmore")

    monkeypatch.setattr(cpp_builder, "get_cpp_compiler", no_compiler)
    with pytest.raises(ConfigError) as err:
        compile_network(_tiny_model(), True)
    msg = str(err.value)
    assert "\n" not in msg and "C++ compiler" in msg and "run without --compile" in msg
    assert compile_network(_tiny_model(), False) is not None   # off never looks

    monkeypatch.undo()

    def refuses(*args, **kwargs):
        raise RuntimeError("Dynamo is not supported on this Python\ndetails")

    monkeypatch.setattr(torch, "compile", refuses)
    with pytest.raises(ConfigError, match=r"^--compile: torch.compile could not set up \(Dynamo is not supported"):
        compile_network(_tiny_model(), True)


# --------------------------------------------------------------------------- compiled (seconds each)


@pytest.fixture(scope="module")
def pair():
    """One eager tiny GG-CNN and the same module compiled (compiled once for every test below)."""
    model = _tiny_model()
    return model, compile_network(model, True)


@pytest.mark.slow
def test_compiled_outputs_equal_the_eager_ones(pair):
    model, compiled = pair
    rgb, _ = _inputs()
    with torch.inference_mode():
        eager, comp = model(rgb), compiled(rgb)
    assert type(comp) is type(eager)
    for e, c in zip(eager, comp):
        assert torch.allclose(e, c, atol=1e-5, rtol=1e-4)


@pytest.mark.slow
def test_a_pqgd_step_through_the_compiled_network_moves_every_pixel_the_same_way(pair):
    from qfaap.attack.pqgd import pqgd

    model, compiled = pair
    rgb, mask = _inputs()
    flags = [p.requires_grad for p in model.parameters()]
    eager, comp = pqgd(model, rgb, mask, iters=1), pqgd(compiled, rgb, mask, iters=1)
    inside = mask.expand_as(rgb)
    step = (eager - rgb)[inside]
    assert step.abs().max() > 0                                             # the step moved pixels
    assert torch.equal(step.sign(), (comp - rgb)[inside].sign())           # the input gradient's signs agree
    assert torch.allclose(eager, comp, atol=1e-6)
    assert torch.equal(comp[~inside], rgb[~inside])                         # nothing moves outside the mask
    assert [p.requires_grad for p in model.parameters()] == flags and not compiled.training
    assert all(p.grad is None for p in model.parameters())                 # no weight gradient was written


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from qfaap.data.synthetic import write_toy_cornell
    from qfaap.models.checkpoint import save_checkpoint

    base = tmp_path_factory.mktemp("compile")
    root = write_toy_cornell(base / "toy", 12, size=64, seed=1)
    ckpt = save_checkpoint(base / "ggcnn.pt", _tiny_model(),
                           train_config={"dataset": "cornell", "root": str(root), "split_mode": "image",
                                         "split_ratio": 0.5, "split_seed": 123})
    return base, root, ckpt


def _results(path):
    with open(path, newline="") as fh:
        return {r["method"]: r for r in csv.DictReader(fh)}


@pytest.mark.slow
def test_eval_compile_scores_as_eager(toy, capsys):
    from qfaap.cli import main

    base, root, ckpt = toy
    patch = base / "aqp.pt"
    torch.save(torch.rand(3, S, S, generator=torch.Generator().manual_seed(2)), patch)
    common = ["eval", "--checkpoint", str(ckpt), "--patch", str(patch), "--limit", "3", "--batch-size", "3",
              "--device", "cpu", "--overlays", "0", "--no-noise", "--pqgd-iters", "1", "--no-progress"]
    assert main([*common, "--out", str(base / "eager")]) == 0
    assert main([*common, "--out", str(base / "compiled"), "--compile"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert sum(", torch.compile, torch " in line for line in lines) == 1   # the compiled run's protocol line
    assert "compile: true" in (base / "compiled" / "config.yaml").read_text()
    eager, compiled = _results(base / "eager" / "results.csv"), _results(base / "compiled" / "results.csv")
    assert set(eager) == set(compiled) == {"original", "AQP", "AQP&PQGD"}
    for method, row in eager.items():
        for key in ("q_acc", "q_acc_raw", "o_acc", "ring_max_q"):
            assert float(compiled[method][key]) == pytest.approx(float(row[key]), abs=1e-6), (method, key)


@pytest.mark.slow
def test_train_model_compile_saves_the_plain_weights(toy):
    from qfaap.models.checkpoint import load_checkpoint, read_checkpoint
    from qfaap.training.loop import train

    base, root, _ = toy
    out = base / "train"
    cfg = TrainConfig(root=str(root), model="ggcnn", input_size=S, channel_size=8, epochs=1, batch_size=2,
                      batches_per_epoch=2, num_workers=0, max_eval_samples=2, progress=False, device="cpu",
                      compile=True, out=str(out))
    assert train(cfg)["global_step"] == 2
    assert "compile: true" in (out / "config.yaml").read_text()
    for name in ("last.pt", "best.pt"):
        data = read_checkpoint(out / name)
        assert data["train_config"]["compile"] is True
        assert data["state_dict"] and not any("_orig_mod" in k for k in data["state_dict"]), name
        load_checkpoint(out / name)   # rebuilds and loads strictly


@pytest.mark.slow
def test_bench_attack_measures_eager_against_compiled(capsys):
    from helpers import load_script

    bench = load_script("bench_attack")
    r = bench.bench_compile("ggcnn", torch.device("cpu"), batch=2, precision="fp32", channels_last=True, warmup=0,
                            repeats=1, size=S, channel_size=8)
    assert r["size"] == S and r["eager"] > 0 and r["compiled"] > 0 and r["compile_s"] >= 0
    assert r["same_sign"] == 1.0
