"""`estim` stands alone: importing it (and its evaluation harness) loads neither `sim` nor pybullet."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.parametrize("module", ["estim", "estim.evaluation"])
def test_estim_imports_neither_sim_nor_pybullet(module):
    code = (f"import {module}, sys; loaded = [m for m in ('sim', 'pybullet') if m in sys.modules]; "
            "assert not loaded, loaded")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
