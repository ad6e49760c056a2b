"""scripts/bench_methods.py runs end to end on two simulator frames (its numbers are not checked)."""

import re

import pytest
from helpers import load_script


@pytest.mark.slow
def test_quick_run_times_every_method(capsys):
    pytest.importorskip("pybullet")
    mod = load_script("bench_methods")
    methods = ["original-sz", "adjacent-sz", "qfaap-adjacent-sz"]
    assert mod.main(["--quick", "--methods", *methods, "--clearance-mm", "10"]) == 0
    out = capsys.readouterr().out
    assert "2 ND-ACC frames x 1" in out and "clearance 10 mm" in out
    for m in methods:
        assert re.search(rf"^  {re.escape(m)}\s+median [\d.]+  min [\d.]+$", out, re.M), m
