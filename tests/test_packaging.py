"""Packaging: a wheel carries the built-in scenarios and works outside the source tree."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


@pytest.mark.slow
def test_wheel_install_finds_the_builtin_scenarios(tmp_path):
    wheel_dir = tmp_path / "wheel"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "-w", str(wheel_dir), str(ROOT)], check=True, cwd=tmp_path)
    wheel = next(wheel_dir.glob("estim-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert {"sim/scenarios/lund2002.toml", "sim/scenarios/tennis.toml"} <= set(names)
    assert any(n.startswith("estim/ballistic/") for n in names) and any(n.startswith("estim/jacnet/") for n in names)
    assert {"sim/assets/irb2000/irb2000.urdf", "sim/assets/rt100/rt100.urdf"} <= set(names)
    assert "estim/flights/data/trajectories.csv" in names   # the real flights (datasets/table_tennis_125hz)
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target),
                    str(wheel)], check=True, cwd=tmp_path)
    env = dict(os.environ, PYTHONPATH=str(target))
    code = ("import sim.scenario as s, pathlib; sc = s.load_scenario('tennis'); "
            "assert 'site' in str(pathlib.Path(s.__file__)), s.__file__; print(sc.name, len(s.builtin_scenarios()))")
    out = subprocess.run([sys.executable, "-c", code], check=True, cwd=tmp_path, env=env,
                         capture_output=True, text=True).stdout
    n_builtin = len(list((Path(__file__).parents[1] / "datasets" / "scenarios").glob("*.toml")))
    assert out.split() == ["tennis", str(n_builtin)]
