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

import platform

import numpy as np

import estim
from estim.bench.report import BenchReport, BenchRow, machine_info
from estim.bench.timing import best_of
from sim.analytic import analytic_track, track_from_images
from sim.scenario import load_scenario
from sim.world import ThrowWorld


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
    with ThrowWorld(scenario.ball, rig, g=scenario.g, lighting="flat") as world:
        flight = world.throw(p0, v0, scenario.frame_period_s, n_frames, render=False)

        def render_all() -> np.ndarray:
            out = []
            for p in flight.p_world:
                world.place_ball(p)
                out.append(world.render_frame())
            return np.stack(out)

        images = render_all()
        t_render = best_of(render_all, repeats) / n_frames
    t_detect = best_of(lambda: track_from_images(images, flight.t_s, scenario.ball.rgb, mode="exact"),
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
    t_analytic = best_of(lambda: analytic_track(rig, p, t, rng, sigma_px=0.5, dropout_probability=0.05,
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
        t_tri = best_of(lambda m=method: estim.triangulate(rig, uv, method=m, on_degenerate="nan"), repeats)
        rows.append(BenchRow(f"triangulate {method!r} ({len(uv)} pairs)", 1e6 * t_tri / len(uv), "us/point"))

    machine = {**machine_info(), "python": platform.python_version(), "estim": estim.__version__}
    return BenchReport(tuple(rows), machine, title="estim bench sim")
