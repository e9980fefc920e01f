"""``estim bench bounce`` measures what it says, from estim alone (no simulator)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from estim.bench import bounce


def test_the_benchmark_flight_bounces_on_the_table():
    t, p = bounce.flight(250.0, 150)
    assert p.shape == (150, 3) and np.isfinite(p).all()
    gap = bounce.TABLE.gap(p)
    assert gap.min() == pytest.approx(0.0, abs=3e-3) and (gap > -1e-9)[:100].all()   # it touches, never sinks


@pytest.mark.slow
def test_bounce_bench_rows_and_no_sim():
    report = bounce.run_bounce_bench(quick=True)
    names = [r.name for r in report.rows]
    assert "batch_one_flight_1cam_ms" in names and "online_update_isam2_drag_spin_bounce_ms" in names
    assert all(r.value > 0 and np.isfinite(r.value) for r in report.rows)
    code = "import sys, estim.bench.bounce; assert 'sim' not in sys.modules and 'pybullet' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
