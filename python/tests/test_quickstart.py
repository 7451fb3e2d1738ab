"""Issue #40's closing script, `python/examples/quickstart.py`: at most 30 lines, and
where PyTorch and MuJoCo are installed it runs: PyTorch predicts the model's numbers to
1e-5 and the pole stays up for the whole episode."""

from __future__ import annotations

import importlib.util
import pathlib
import re
import subprocess
import sys

import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "examples" / "quickstart.py"


def test_the_script_is_at_most_30_lines():
    assert len(SCRIPT.read_text().splitlines()) <= 30


@pytest.mark.skipif(
    any(importlib.util.find_spec(m) is None for m in ("torch", "gymnasium", "mujoco")),
    reason="needs torch and gymnasium[mujoco] (python/test.sh installs no torch)",
)
def test_the_script_trains_loads_into_pytorch_and_balances(tmp_path):
    out = subprocess.run([sys.executable, SCRIPT], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr
    gap = float(re.search(r"largest difference (\S+)", out.stdout).group(1))
    assert gap < 1e-5, out.stdout
    assert "lasted 1000 of 1000 steps" in out.stdout, out.stdout
