"""`pytest` as users call it (the venv's console script, from any folder): the test folders tests/estim and
tests/sim must not shadow the packages estim and sim (pyproject's ``pythonpath``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_plain_pytest_collects_the_package_tests(tmp_path):
    pytest_exe = Path(sys.executable).parent / "pytest"
    cmd = [str(pytest_exe)] if pytest_exe.exists() else [sys.executable, "-c", "import pytest; pytest.main()"]
    out = subprocess.run([*cmd, "--collect-only", "-q", "-p", "no:cacheprovider", "--rootdir", str(ROOT),
                          str(ROOT / "tests" / "estim" / "test_camera.py"), str(ROOT / "tests" / "sim" / "test_world.py")],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "error" not in out.stdout.lower()
    assert "test_camera.py::" in out.stdout and "test_world.py::" in out.stdout
