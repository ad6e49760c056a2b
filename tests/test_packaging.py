"""A non-editable install carries every shipped asset: build the wheel offline and look inside."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_wheel_holds_every_file_under_qfaap_shipped_assets(tmp_path):
    pytest.importorskip("setuptools")
    # Build from a copy: an in-tree build would write build/ and *.egg-info into the checkout.
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(REPO / name, src / name)
    shutil.copytree(REPO / "qfaap", src / "qfaap", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    # a file two folders deep, which a one-level pattern such as assets/* would leave out
    probe = src / "qfaap" / "shipped" / "assets" / "zz-probe" / "nested" / "deeper.txt"
    probe.parent.mkdir(parents=True)
    probe.write_text("probe\n")
    dist = tmp_path / "dist"
    env = dict(os.environ, PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation",
                           "-w", str(dist), "-q"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = dist.glob("qfaap-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        assets = sorted(p for p in (src / "qfaap" / "shipped" / "assets").rglob("*") if p.is_file())
        assert len(assets) > 4          # at least one model folder and the probe
        for path in assets:
            member = path.relative_to(src).as_posix()
            assert member in names, f"{member} is not in the wheel"
            assert zf.read(member) == path.read_bytes(), member
        gripper = "qfaap/policy/xarm_gripper.json"     # the policy's measured gripper travels with the code
        assert zf.read(gripper) == (src / gripper).read_bytes()
    assert "qfaap/shipped/registry.py" in names and "qfaap/shipped/cards.py" in names
