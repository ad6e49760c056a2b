import pytest

pytest.importorskip("pybullet")
pytest.importorskip("pybullet_data")
