"""qfaap.runtime.precision: the choice of fp32 / bf16 from the hardware, the autocast context, fp32 maps out."""

from __future__ import annotations

import pytest
import torch

import qfaap.runtime.precision as P
from qfaap.errors import ConfigError
from qfaap.models import create_model
from qfaap.models.base import GraspMaps


@pytest.fixture(autouse=True)
def fresh_detection():
    """Every test detects afresh, and leaves no answer (perhaps of a monkeypatched detection) to the next."""
    P.clear_precision_cache()
    yield
    P.clear_precision_cache()


@pytest.fixture
def no_override(monkeypatch):
    """The detection as a user's process sees it (the test suite pins QFAAP_CPU_BF16=0 in conftest)."""
    monkeypatch.delenv("QFAAP_CPU_BF16", raising=False)


def test_names():
    assert [P.check_precision(n) for n in P.PRECISIONS] == list(P.PRECISIONS)
    for bad in ("fp16", "float32", "", None, 16):
        with pytest.raises(ConfigError) as exc:
            P.check_precision(bad)
        assert "\n" not in str(exc.value) and "auto, fp32, bf16" in str(exc.value)
    with pytest.raises(ConfigError, match="fp16 is not offered"):
        P.check_precision("fp16")


def test_explicit_choices_on_cpu(monkeypatch):
    # an explicit precision never consults the hardware
    monkeypatch.setattr(P, "cpu_has_native_bf16", lambda: pytest.fail("fp32/bf16 must not detect"))
    assert P.resolve_precision("fp32", "cpu") == "fp32"
    assert P.resolve_precision("bf16", torch.device("cpu")) == "bf16"
    with pytest.raises(ConfigError, match="fp16"):
        P.resolve_precision("fp16", "cpu")


@pytest.mark.parametrize("native, faster, expected", [
    (False, True, "fp32"),    # no AMX / AVX-512-BF16: fp32, and no timing is run
    (True, True, "bf16"),
    (True, False, "fp32"),    # the instructions exist but bf16 measured no faster (e.g. some AMD CPUs)
])
def test_auto_on_cpu_follows_detection_and_timing(monkeypatch, no_override, native, faster, expected):
    timed = []
    monkeypatch.setattr(P, "cpu_has_native_bf16", lambda: native)
    monkeypatch.setattr(P, "cpu_bf16_is_faster", lambda threads: timed.append(threads) or faster)
    assert P.resolve_precision("auto", "cpu") == expected
    assert bool(timed) == native


def test_environment_overrides_detection(monkeypatch):
    monkeypatch.setattr(P, "cpu_bf16_flags", lambda: {"amx_bf16"})
    monkeypatch.setattr(P, "cpu_bf16_is_faster", lambda threads: pytest.fail("a forced choice runs no timing"))
    monkeypatch.setenv("QFAAP_CPU_BF16", "0")
    assert not P.cpu_has_native_bf16() and P.resolve_precision("auto", "cpu") == "fp32"
    monkeypatch.setenv("QFAAP_CPU_BF16", "1")
    monkeypatch.setattr(P, "cpu_bf16_flags", lambda: set())
    assert P.resolve_precision("auto", "cpu") == "fp32"   # auto was decided for this process...
    P.clear_precision_cache()                             # ...until the cache is cleared
    assert P.cpu_has_native_bf16() and P.resolve_precision("auto", "cpu") == "bf16"


def test_proc_cpuinfo_parser(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: GenuineIntel\nflags\t\t: fpu sse avx512f amx_tile amx_bf16 "
                    "avx512_bf16\n\nprocessor\t: 1\nflags\t\t: fpu\n")
    assert P._proc_cpuinfo_flags(info) == {"fpu", "sse", "avx512f", "amx_tile", "amx_bf16", "avx512_bf16"}
    assert P._proc_cpuinfo_flags(tmp_path / "absent") == set()


def test_cpu_flags_from_torch_and_proc_cpuinfo(monkeypatch, no_override):
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {"avx512_f": True, "amx_bf16": False})
    monkeypatch.setattr(P, "_proc_cpuinfo_flags", lambda path="/proc/cpuinfo": set())
    assert P.cpu_bf16_flags() == set() and not P.cpu_has_native_bf16()
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {"avx512_bf16": True, "amx_bf16": True})
    P.clear_precision_cache()   # the flags are read once per process
    assert P.cpu_bf16_flags() == {"avx512_bf16", "amx_bf16"} and P.cpu_has_native_bf16()
    # a torch that cannot tell: /proc/cpuinfo's flags decide
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {})
    monkeypatch.setattr(P, "_proc_cpuinfo_flags", lambda path="/proc/cpuinfo": {"fpu", "avx512_bf16"})
    P.clear_precision_cache()
    assert P.cpu_bf16_flags() == {"avx512_bf16"} and P.cpu_has_native_bf16()


@pytest.fixture
def counted(monkeypatch, no_override):
    """Counters on every detection ``auto`` may run: torch's CPU flags, /proc/cpuinfo, the timing, CUDA's bf16."""
    calls = {"flags": 0, "cpuinfo": 0, "timing": 0, "cuda": 0}

    def count(what, value):
        calls[what] += 1
        return value

    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: count("flags", {"amx_bf16": True}))
    monkeypatch.setattr(P, "_proc_cpuinfo_flags", lambda path="/proc/cpuinfo": count("cpuinfo", frozenset()))
    monkeypatch.setattr(P, "cpu_bf16_is_faster", lambda threads: count("timing", True))
    monkeypatch.setattr(P, "cuda_supports_bf16", lambda device: count("cuda", True))
    return calls


def test_auto_is_resolved_once_per_device(counted):
    for device in ("cpu", torch.device("cpu"), None, "cpu:0", "cpu"):
        assert P.resolve_precision("auto", device) == "bf16"
    assert P.cpu_has_native_bf16() and P.cpu_bf16_flags() == {"amx_bf16"}   # the flags, too, are read once
    assert counted == {"flags": 1, "cpuinfo": 1, "timing": 1, "cuda": 0}
    # each device is decided on its own
    for device in ("cuda:0", torch.device("cuda", 0), "cuda:1", "cuda:1"):
        assert P.resolve_precision("auto", device) == "bf16"
    assert counted == {"flags": 1, "cpuinfo": 1, "timing": 1, "cuda": 2}


def test_clearing_the_cache_detects_again(counted):
    assert P.resolve_precision("auto", "cpu") == "bf16" and P.resolve_precision("auto", "cuda:0") == "bf16"
    assert P.resolve_precision.cache_clear is P.clear_precision_cache   # as a functools cache is cleared
    P.resolve_precision.cache_clear()
    assert P.resolve_precision("auto", "cpu") == "bf16" and P.resolve_precision("auto", "cuda:0") == "bf16"
    assert counted == {"flags": 2, "cpuinfo": 2, "timing": 2, "cuda": 2}


def test_forced_precisions_never_detect(counted):
    for _ in range(3):
        assert P.resolve_precision("fp32", "cpu") == "fp32" and P.resolve_precision("bf16", "cpu") == "bf16"
        assert P.resolve_precision("fp32", "cuda:0") == "fp32" and P.resolve_precision("fp32", "meta") == "fp32"
    assert counted == {"flags": 0, "cpuinfo": 0, "timing": 0, "cuda": 0}
    # an explicit bf16 on a GPU asks the device whether it has bf16 (it is refused where not), nothing more
    assert P.resolve_precision("bf16", "cuda:0") == "bf16"
    assert counted == {"flags": 0, "cpuinfo": 0, "timing": 0, "cuda": 1}


def test_bf16_wins_only_by_a_margin():
    assert P.bf16_wins([0.30, 0.31, 0.29], [0.10, 0.11, 0.12])
    assert not P.bf16_wins([0.30, 0.31, 0.29], [0.28, 0.27, 0.29])   # 1.07x: within timing noise
    assert not P.bf16_wins([0.10, 0.10, 0.10], [0.30, 0.30, 0.30])   # slower


def test_the_timing_runs_once_per_thread_count():
    P.cpu_bf16_is_faster.cache_clear()
    first = P.cpu_bf16_is_faster(1)
    assert isinstance(first, bool) and P.cpu_bf16_is_faster(1) is first
    assert P.cpu_bf16_is_faster.cache_info().hits == 1


@pytest.mark.parametrize("supported", [True, False])
def test_cuda_choice(monkeypatch, supported):
    monkeypatch.setattr(P, "cuda_supports_bf16", lambda device: supported)
    assert P.resolve_precision("auto", "cuda") == ("bf16" if supported else "fp32")
    assert P.resolve_precision("fp32", "cuda:0") == "fp32"
    if supported:
        assert P.resolve_precision("bf16", "cuda") == "bf16"
    else:
        with pytest.raises(ConfigError, match="does not support bf16"):
            P.resolve_precision("bf16", "cuda")


def test_other_devices_run_fp32():
    assert P.resolve_precision("auto", "meta") == "fp32"
    with pytest.raises(ConfigError, match="cpu and cuda"):
        P.resolve_precision("bf16", "meta")


def test_only_the_network_runs_in_bf16_and_the_maps_come_back_fp32():
    torch.manual_seed(0)
    model = create_model("ggcnn", in_channels=3, channel_size=8, input_size=36).eval()
    x = torch.rand(2, 3, 36, 36, requires_grad=True)
    seen = []
    hook = model.register_forward_hook(lambda m, i, out: seen.append(out.quality.dtype))
    try:
        maps = P.network(model, x, precision="bf16")
        with torch.no_grad():
            ref = P.network(model, x, precision="fp32")
    finally:
        hook.remove()
    assert seen == [torch.bfloat16, torch.float32]   # the network itself ran in bf16, then in fp32
    assert isinstance(maps, GraspMaps) and all(m.dtype == torch.float32 for m in maps)
    assert all(p.dtype == torch.float32 for p in model.parameters())
    # bf16 keeps about 3 significant digits: close to fp32, not equal to it
    err, scale = float((maps.quality.detach() - ref.quality).abs().max()), float(ref.quality.abs().max())
    assert 0 < err < 0.05 * scale + 1e-3
    # gradients reach the fp32 input through the casts
    (g,) = torch.autograd.grad(maps.quality.sum(), x)
    assert g.dtype == torch.float32 and bool(torch.isfinite(g).all()) and float(g.abs().sum()) > 0
    with P.autocast("fp32", "cpu"):
        assert torch.mm(torch.ones(2, 2), torch.ones(2, 2)).dtype == torch.float32
    with P.autocast("bf16", "cpu"):
        assert torch.mm(torch.ones(2, 2), torch.ones(2, 2)).dtype == torch.bfloat16
    assert P.describe("bf16") == "bf16 autocast" and P.describe("fp32") == "fp32"


def test_as_fp32_keeps_the_container():
    t = (torch.ones(1, dtype=torch.bfloat16), torch.zeros(1, dtype=torch.bfloat16))
    out = P.as_fp32(t)
    assert type(out) is tuple and all(v.dtype == torch.float32 for v in out)
    maps = P.as_fp32(GraspMaps(*(torch.ones(1, 1, 2, 2, dtype=torch.bfloat16) for _ in range(4))))
    assert isinstance(maps, GraspMaps) and maps.width.dtype == torch.float32


def test_pqgd_and_policy_refuse_an_unknown_precision():
    from qfaap.attack.pqgd import pqgd
    from qfaap.errors import AttackError
    from qfaap.policy.config import PolicyConfig, PolicyError

    model = create_model("ggcnn", in_channels=3, channel_size=8, input_size=36)
    with pytest.raises(AttackError, match="unknown precision 'fp16'"):
        pqgd(model, torch.rand(1, 3, 36, 36), torch.ones(36, 36, dtype=torch.bool), precision="fp16")
    with pytest.raises(PolicyError, match="unknown precision 'half'"):
        PolicyConfig(precision="half")
