"""scripts/bench_methods.py runs end to end on two simulator frames (its numbers are not checked)."""

import importlib.util
import re
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "bench_methods.py"


@pytest.mark.slow
def test_quick_run_times_every_method(capsys):
    pytest.importorskip("pybullet")
    spec = importlib.util.spec_from_file_location("bench_methods", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    methods = ["original-sz", "adjacent-sz", "qfaap-adjacent-sz"]
    assert mod.main(["--quick", "--methods", *methods, "--clearance-mm", "10"]) == 0
    out = capsys.readouterr().out
    assert "2 ND-ACC frames x 1" in out and "clearance 10 mm" in out
    for m in methods:
        assert re.search(rf"^  {re.escape(m)}\s+median [\d.]+  min [\d.]+$", out, re.M), m
