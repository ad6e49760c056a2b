"""The README's notebook example runs as written (and docs/api.md shows the same code)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from qfaap.shipped import shipped_model

REPO = Path(__file__).resolve().parents[1]
MARKER = "<!-- api-example -->"


def _example(text: str) -> str:
    m = re.search(re.escape(MARKER) + r"\n```python\n(.*?)\n```\n", text, re.S)
    assert m, f"no python block after {MARKER}"
    return m.group(1)


def test_docs_api_shows_the_readme_example():
    code = _example((REPO / "README.md").read_text())
    assert f"```python\n{code}\n```" in (REPO / "docs" / "api.md").read_text()


SIZE = shipped_model().card["model"]["input_size"]   # the example runs on the shipped default


@pytest.mark.slow
def test_readme_example_runs(tmp_path, monkeypatch, capsys):
    pytest.importorskip("pybullet")
    code = _example((REPO / "README.md").read_text())
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(code, "README.md (api example)", "exec"), ns)

    assert sorted(p.name for p in tmp_path.iterdir()) == ["toy"]    # save=False and no write(): no run folder
    aqp, table, outs, mask = ns["aqp"], ns["table"], ns["outs"], ns["mask"]
    assert aqp.run_dir is None and len(aqp.epochs) == 2 and ns["patch"].shape == (3, SIZE, SIZE)
    assert [r["method"] for r in table.rows][-2:] == ["AQP&PQGD (N=1)", "AQP&PQGD (N=3)"]
    assert 0.0 <= ns["q_acc"] <= 1.0 and all(r["images"] == 4 for r in table.rows)
    assert set(outs) == {"original", "qfaap"} and mask.any()
    g = outs["qfaap"].grasp
    if g is not None:   # qfaap zeroes the hand: its grasp is never on it
        assert not mask[int(round(g[1])), int(round(g[0]))]
    printed = capsys.readouterr().out
    assert "| AQP&PQGD (N=3)" in printed and "epoch 2/2" in printed
