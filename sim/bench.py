"""`estim bench sim`: throughput of rendering, analytic detection and triangulation.

Measured here, never asserted in tests (timings depend on the machine). Each
figure is the best of a few repetitions (the least disturbed by other load)
and is reported next to what the issue asks:

- rendered stereo frame pairs per second (render both cameras + detect), as a
  ratio to the camera rate (33.33 Hz);
- analytic stereo detections per second (target >= 10^4 x the camera rate);
- triangulation of 10^5 point pairs by "dlt" and "optimal" [us per point].
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

import estim
from sim.analytic import analytic_track, track_from_images
from sim.scenario import load_scenario
from sim.world import ThrowWorld


def _best_of(fn: Callable[[], object], repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best)


@dataclass(frozen=True)
class BenchRow:
    name: str
    value: float
    unit: str
    note: str = ""


@dataclass(frozen=True)
class BenchReport:
    rows: tuple[BenchRow, ...]
    machine: dict[str, str] = field(default_factory=dict)
    title: str = "estim bench sim"

    def table(self) -> str:
        width = max(len(r.name) for r in self.rows)
        lines = [f"{self.title}  ({self.machine.get('cpu', '?')}, {self.machine.get('cores', '?')} cores)"]
        for r in self.rows:
            lines.append(f"  {r.name:<{width}}  {r.value:>14.4g} {r.unit:<12} {r.note}")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, object]:
        return {"title": self.title, "machine": self.machine,
                "results": [{"name": r.name, "value": r.value, "unit": r.unit, "note": r.note} for r in self.rows]}


def run_sim_bench(quick: bool = False) -> BenchReport:
    """Run the three measurements on the lund2002 rig (the thesis's cameras)."""
    scenario = load_scenario("lund2002")
    rig = scenario.rig
    rate_hz = scenario.rate_hz
    repeats = 1 if quick else 3
    rows = []

    # 1. rendering + detection of stereo frame pairs (TinyRenderer, flat light, exact colour)
    p0, v0 = scenario.throw.nominal()
    n_frames = 5 if quick else scenario.n_frames
    with ThrowWorld(scenario.ball, rig, g_mps2=scenario.g_mps2, lighting="flat") as world:
        flight = world.throw(p0, v0, scenario.frame_period_s, n_frames, render=False)

        def render_all() -> np.ndarray:
            out = []
            for p in flight.p_world:
                world.place_ball(p)
                out.append(world.render_frame())
            return np.stack(out)

        images = render_all()
        t_render = _best_of(render_all, repeats) / n_frames
    t_detect = _best_of(lambda: track_from_images(images, flight.t_s, scenario.ball.rgb, mode="exact"),
                        repeats) / n_frames
    pairs_per_s = 1.0 / (t_render + t_detect)
    rows += [
        BenchRow("render stereo pair (TinyRenderer)", 1e3 * t_render, "ms/pair"),
        BenchRow("detect stereo pair (exact colour)", 1e3 * t_detect, "ms/pair"),
        BenchRow("rendered pairs per second", pairs_per_s, "pairs/s",
                 f"= {pairs_per_s / rate_hz:.2f} x the {rate_hz:.2f} Hz camera rate"),
    ]

    # 2. analytic detections: projection + noise + dropouts + outliers, vectorised
    n = 20_000 if quick else 200_000
    t = np.arange(n) * 1e-5
    p = np.array([-1.5, -0.4, 1.4]) + 0.5 * np.sin(np.column_stack([t * 3.0, t * 5.0, t * 7.0]))
    rng = np.random.default_rng(0)
    t_analytic = _best_of(lambda: analytic_track(rig, p, t, rng, sigma_px=0.5, dropout_probability=0.05,
                                                 outlier_probability=0.01), repeats)
    per_s = n / t_analytic
    rows.append(BenchRow("analytic stereo detections per second", per_s, "det/s",
                         f"= {per_s / rate_hz:.3g} x camera rate (target >= 1e4 x)"))

    # 3. triangulation of 10^5 noisy pairs
    n_tri = 10_000 if quick else 100_000
    rng = np.random.default_rng(1)
    p_tri = np.array([-1.5, -0.4, 1.4]) + rng.normal(scale=[0.8, 0.2, 0.15], size=(n_tri, 3))
    uv = rig.project(p_tri) + rng.normal(scale=0.5, size=(n_tri, 2, 2))
    uv = uv[np.isfinite(uv).all(axis=(1, 2))]
    for method in ("dlt", "optimal"):
        t_tri = _best_of(lambda m=method: estim.triangulate(rig, uv, method=m, on_degenerate="nan"), repeats)
        rows.append(BenchRow(f"triangulate {method!r} ({len(uv)} pairs)", 1e6 * t_tri / len(uv), "us/point"))

    machine = {"cpu": platform.processor() or platform.machine(), "cores": str(os.cpu_count()),
               "python": platform.python_version(), "estim": estim.__version__}
    return BenchReport(tuple(rows), machine)


# ---------------------------------------------------------------------- estimators
def run_estimator_bench(quick: bool = False) -> BenchReport:
    """`estim bench estimators` (sim/bench_estimators.py)."""
    from sim.bench_estimators import run_estimator_bench as run

    return run(quick)


# ---------------------------------------------------------------------- Jacobian network
def run_jacnet_bench(quick: bool = False) -> BenchReport:
    """Lookup + one Newton step, fits and storage of the network of Jacobians (estim.bench.jacnet)."""
    import sys

    from tqdm import tqdm

    from estim.bench import jacnet as jb

    cases = ("paper",) if quick else ("paper", "industrial")
    results = {}
    # one case at a time with a bar (the industrial case takes about a minute: measure, fit twice, query)
    for name in tqdm(cases, desc="bench jacnet (industrial case ~1 min)", unit="case", file=sys.stderr):
        results.update(jb.run(cases=(name,), n_queries=500 if quick else 2000))
    rows = []
    targets = {"paper": 10.0, "industrial": 15.0}   # issue 13 (were 20 / 40 us)
    for name, r in results.items():
        label = f"{name} ({r['n_nodes']} nodes)"
        rows += [
            BenchRow(f"{label}: lookup + Newton step", r["single_us"], "us/query", f"target <= {targets[name]:.0f} us"),
            BenchRow(f"{label}: same, CPU time", r["single_cpu_us"], "us/query", "less inflated by load"),
            BenchRow(f"{label}: same through public motor_for", r["public_single_us"], "us/query"),
            BenchRow(f"{label}: batch of targets", r["batch_us"], "us/target"),
            BenchRow(f"{label}: factor-graph fit", r["fit_fg_s"], "s", "target <= 0.2 s" if name == "paper" else "target <= 20 s"),
            BenchRow(f"{label}: factor-graph fit, CPU time", r["fit_fg_cpu_s"], "s", "less inflated by load"),
            BenchRow(f"{label}: finite-difference fit", r["fit_fd_s"], "s"),
            BenchRow(f"{label}: median Jacobian error, FD", 100 * r["median_J_err_fd"], "%"),
            BenchRow(f"{label}: median Jacobian error, factor graph", 100 * r["median_J_err_fg"], "%"),
            BenchRow(f"{label}: storage", r["bytes_per_node"], "bytes/node", "target <= 80 (paper: 80)"),
        ]
    machine = {"cpu": platform.processor() or platform.machine(), "cores": str(os.cpu_count())}
    return BenchReport(tuple(rows), machine, title="estim bench jacnet")
