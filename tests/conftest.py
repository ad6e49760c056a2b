"""Shared test fixtures: paths to the real dataset samples (skipped when absent) and toy datasets."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import torch

# Tests run on 2 shared cores; extra intra-op threads only add contention.
torch.set_num_threads(int(os.environ.get("QFAAP_TEST_THREADS", "1")))
# `precision: auto` resolves to fp32 on every CPU in the tests (subprocesses inherit it), so exact
# comparisons hold on machines with and without native bf16; tests of bf16 ask for it by name.
os.environ.setdefault("QFAAP_CPU_BF16", "0")

REAL_SAMPLES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real-samples"


@pytest.fixture
def real_samples() -> Path:
    if not REAL_SAMPLES.is_dir():
        pytest.skip(f"real dataset samples not available at {REAL_SAMPLES}")
    return REAL_SAMPLES


@pytest.fixture
def real_cornell_root(real_samples, tmp_path) -> Path:
    """pcd0100 (RGB, depth, cpos) copied into the original ``ROOT/01/`` layout."""
    folder = tmp_path / "cornell" / "01"
    folder.mkdir(parents=True)
    for name in ("pcd0100r.png", "pcd0100d.tiff", "pcd0100cpos.txt", "pcd0100cneg.txt"):
        shutil.copy(real_samples / "cornell" / name, folder / name)
    return tmp_path / "cornell"


@pytest.fixture
def toy_cornell_root(tmp_path) -> Path:
    """20 procedural 64x64 scenes in the Cornell layout."""
    from qfaap.data.synthetic import write_toy_cornell

    return write_toy_cornell(tmp_path / "toy", 20, size=64, seed=0)

