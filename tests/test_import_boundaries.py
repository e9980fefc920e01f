"""Import boundaries: `estim` never imports the simulator, and the commands that need only estim run without it.

Each check runs in a fresh interpreter whose import system refuses `sim` and pybullet
(a meta-path finder that raises ImportError for them), so that an import of either,
however indirect, fails the check instead of passing unseen because the package
happens to be installed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Run first in every subprocess: `sim` and pybullet (and pybullet_data, pybullet_utils...) are unimportable.
BLOCKER = textwrap.dedent("""
    import sys

    class _Blocked:
        '''Refuse the simulator and pybullet: any import of them raises ImportError.'''

        def find_spec(self, name, path=None, target=None):
            top = name.partition(".")[0]
            if top == "sim" or top.startswith("pybullet"):
                raise ImportError(f"{name} is blocked: this code must not need the simulator")
            return None

    sys.meta_path.insert(0, _Blocked())
    """)


def _run_blocked(code: str, tmp_path: Path, timeout_s: float = 300.0) -> subprocess.CompletedProcess:
    """Run `code` after `BLOCKER` in a new interpreter at the repository root; fail on a nonzero status."""
    script = tmp_path / "blocked.py"
    script.write_text(BLOCKER + "\n" + textwrap.dedent(code))
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=timeout_s)
    assert done.returncode == 0, f"status {done.returncode}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


def test_the_blocker_blocks(tmp_path):
    """The check can fail: with the blocker, importing sim raises ImportError."""
    done = _run_blocked("""
        try:
            import sim.scenario
        except ImportError as exc:
            print("blocked:", exc)
        else:
            raise SystemExit("sim was imported")
        """, tmp_path)
    assert "blocked: sim" in done.stdout


def test_every_estim_module_imports_without_sim_or_pybullet(tmp_path):
    done = _run_blocked("""
        import importlib, pkgutil, sys, traceback
        import estim

        failed = []
        names = [m.name for m in pkgutil.walk_packages(estim.__path__, "estim.")]
        for name in names:
            try:
                importlib.import_module(name)
            except Exception:
                failed.append(f"{name}: {traceback.format_exc(limit=-3)}")
        loaded = sorted(m for m in sys.modules if m == "sim" or m.startswith(("sim.", "pybullet")))
        assert not failed, "\\n".join(failed)
        assert not loaded, loaded
        print(len(names), "modules")
        """, tmp_path)
    assert int(done.stdout.split()[0]) > 50  # the walk really went through the package


@pytest.mark.parametrize("module", ["estim_cli", "estim_cli.commands.flights", "estim_cli.commands.bench",
                                    "estim_cli.commands.estimators", "estim_cli.commands.track", "estim.track_report"])
def test_cli_modules_of_estim_only_commands_import_no_sim(tmp_path, module):
    _run_blocked(f"""
        import sys
        import {module}
        from estim_cli.app import build_parser

        build_parser()  # every command's parser, as `estim` builds it before running one
        loaded = sorted(m for m in sys.modules if m == "sim" or m.startswith(("sim.", "pybullet")))
        assert not loaded, loaded
        """, tmp_path)


def test_bench_estimators_and_geometry_run_without_sim(tmp_path):
    """``estim bench estimators --quick`` and ``estim bench geometry --quick`` through `estim_cli.main`."""
    _run_blocked("""
        import json
        from estim_cli import main

        assert main(["bench", "estimators", "--quick", "--json", "est.json"]) == 0
        assert main(["bench", "geometry", "--quick", "--json", "geo.json"]) == 0
        """, tmp_path)
    est = json.loads((tmp_path / "est.json").read_text())
    assert est["title"] == "estim bench estimators" and set(est) == {"title", "machine", "results"}
    names = {r["name"] for r in est["results"]}
    assert {"online update 'kf'", "batch 'gtsam', one 20-frame throw"} <= names
    assert all(r["value"] > 0 for r in est["results"] if r["name"].startswith("online update"))
    geo = json.loads((tmp_path / "geo.json").read_text())
    assert geo["title"].startswith("estim bench geometry")


@pytest.mark.slow
def test_flights_table_tennis_runs_without_sim_or_pybullet(tmp_path):
    """``estim flights table-tennis --frames 20 --json OUT``, a real run, with sim and pybullet unimportable."""
    _run_blocked("""
        from estim_cli import main

        assert main(["flights", "table-tennis", "--frames", "20", "--json", "flights.json"]) == 0
        """, tmp_path, timeout_s=1200.0)
    out = json.loads((tmp_path / "flights.json").read_text())
    assert set(out) >= {"shots", "summary"} and len(out["shots"]) > 100
    assert {"shot_id", "cv_fold", "status", "pred_crossing_mm"} <= set(out["shots"][0])


def test_estim_estimators_lists_the_capability_table_without_sim(tmp_path):
    out = _run_blocked("from estim_cli import main; raise SystemExit(main(['estimators']))", tmp_path)
    assert "isam2_drag_spin" in out.stdout and "sensors: any" in out.stdout
