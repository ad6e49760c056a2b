"""A tiny model checkpoint and patch for the protocol tests (written per test session, never shipped)."""

from __future__ import annotations

import pytest
from helpers import write_tiny_assets

pytest.importorskip("pybullet")
pytest.importorskip("pybullet_data")

#: the render size of the trial tests: the simulator's 224 view (GG-CNN needs a multiple of 12)
SIZE = 228


@pytest.fixture(scope="session")
def tiny_assets(tmp_path_factory):
    return write_tiny_assets(tmp_path_factory.mktemp("assets"), input_size=SIZE, patch_side=32)
