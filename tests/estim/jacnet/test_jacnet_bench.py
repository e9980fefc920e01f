"""The benchmark helpers run and report (no timing assertions)."""

from __future__ import annotations

import numpy as np

from estim.bench import jacnet as bench


def test_bench_helpers_report_numbers():
    case = bench.make_case("paper", rng=np.random.default_rng(0))
    assert case.samples.n_nodes == 680
    cpu = {}
    net, fit_s = bench.time_fit(case.samples, "finite_difference", cpu=cpu)
    assert fit_s > 0 and cpu["best_s"] > 0
    rng = np.random.default_rng(1)
    t = bench.time_query(net, bench.random_targets(case, 20, rng), rng, repeats=1)
    assert set(t) == {"single_us", "single_cpu_us", "public_single_us", "batch_us", "index_build_s"}
    assert all(v > 0 for v in t.values())
    assert 0 < np.median(bench.jacobian_errors(case, net)) < 0.5
