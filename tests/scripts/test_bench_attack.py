"""scripts/bench_attack.py runs end to end at a tiny size (its numbers are not checked: no timed assertions)."""

import re

from helpers import load_script



def test_quick_run_prints_every_case_at_both_precisions(capsys):
    # the compile comparison has its own test (tests/runtime/test_compile.py): it costs ~20 s of compilation
    assert load_script("bench_attack").main(["--quick", "--models", "ggcnn", "--threads", "1", "--no-compile"]) == 0
    out = capsys.readouterr().out
    # conftest pins QFAAP_CPU_BF16=0, so auto resolves to fp32 whatever this CPU has
    assert "--precision auto picks fp32 here" in out
    assert re.search(r"^ggcnn\s+48\s+[\d.]+", out, re.M)            # section 1, the fp32 attack-loop floor
    assert re.search(r"^ggcnn \(48 px\)\s+fp32 ms\s+bf16 ms\s+fp32/bf16$", out, re.M)
    cases = ["PQGD step (batch 1)", "AQP step (batch 8)", "training step (batch 8)",
             "policy frame, 4 methods, N=5", "policy frame, qfaap, N=5"]
    for case in cases:
        row = re.search(rf"^{re.escape(case)}\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)$", out, re.M)
        assert row, case
        fp32_ms, bf16_ms, ratio = map(float, row.groups())
        assert fp32_ms > 0 and bf16_ms > 0 and abs(ratio - fp32_ms / bf16_ms) <= 0.01 + 0.01 * ratio
