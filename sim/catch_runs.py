"""The catch Monte Carlo: many seeded throws of `run_catch`, serially or on Dask.

Throw i of estimator e is one item of `estim.parallel.parallel_map`. Its randomness
comes from its own seed (``throw_rngs(seed, ...)[i]`` inside `run_catch`), and its
pybullet world (and client) is created inside the task, on the worker, and never
pickled: the results are the same for 1, 2 or N workers and for any chunking.

With ``render_once`` (rendered mode) a throw is one item for all the estimators: its frames
are rendered once, in a world without the arm (`sim.catch.render_detections_once`), and
every estimator's loop replays those detections (the cup then never hides the ball).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

from estim.errors import InvalidInputError
from estim.parallel import ExecutorSpec, parallel_map
from sim.catch import CatchResult, catch_estimators, render_detections_once, run_catch
from sim.catch_table import check_table_estimator
from sim.scenario import Scenario


def _catch_one(scenario: Scenario, seed: int, mode: str, latency_s: float,
               item: tuple[str, int, bool]) -> CatchResult:
    """One task item: (estimator, throw index, recorded: keep its rendered images and predicted paths)."""
    name, throw_index, recorded = item
    kwargs = {"latency_s": latency_s} if latency_s else {}
    return run_catch(scenario, name, seed=seed, throw_index=throw_index, mode=mode,
                     keep_images=recorded and mode == "render", record_paths=recorded, **kwargs)


def _catch_shared(scenario: Scenario, seed: int, latency_s: float, names: tuple[str, ...],
                  throw_index: int) -> tuple[CatchResult, ...]:
    """One task item of ``render_once``: throw `throw_index` rendered once, each estimator on its detections."""
    uv = render_detections_once(scenario, seed, throw_index)
    kwargs = {"latency_s": latency_s} if latency_s else {}
    return tuple(run_catch(scenario, name, seed=seed, throw_index=throw_index, mode="render", detections_px=uv,
                           **kwargs) for name in names)


def run_catches(
    scenario: Scenario,
    estimator_names: Sequence[str],
    n_throws: int,
    *,
    seed: int = 0,
    mode: str = "analytic",
    executor: ExecutorSpec = None,
    progress: bool = True,
    chunk_size: int | str = "guided",
    latency_s: float = 0.0,
    keep_first_images: bool = False,
    render_once: bool = False,
) -> dict[str, tuple[CatchResult, ...]]:
    """Throws ``0 .. n_throws - 1`` of `scenario` caught by each estimator.

    Parameters
    ----------
    scenario : Scenario
    estimator_names : sequence of str
        Online estimators (`sim.catch.catch_estimators`); each sees the same throws.
    n_throws : int
        Throws per estimator (>= 1).
    seed : int
        The run's seed; throw i draws from its own child seed (`sim.generate.throw_rngs`).
    mode : {"render", "analytic"}
    executor : ExecutorSpec
        None (a plain loop here), a number of workers, a scheduler address, a
        `dask.distributed.Client` or a `concurrent.futures.Executor` (`estim.parallel`).
    progress : bool
        One bar over all ``len(estimator_names) * n_throws`` throws.
    chunk_size : int or "guided"
        Throws per task. Default ``"guided"`` (`estim.parallel.parallel_map`): chunks
        of about the remaining throws over 4 per worker, down to one throw each at
        the end, so that the workers finish together with few tasks (a task's own
        cost in Dask is small beside a throw's, but not nothing).
    latency_s : float
        Processing latency [s]: the arm acts on a frame's prediction this long after
        the frame (`run_catch`).
    keep_first_images : bool
        Keep the rendered images and the predicted paths of each estimator's throw 0 (for a
        recording; not with ``render_once``).
    render_once : bool
        Rendered mode: render each throw once, for all the estimators (module docstring).

    Returns
    -------
    dict
        Estimator name -> its `CatchResult` per throw, in throw order.
    """
    names = list(estimator_names)
    if not names:
        raise InvalidInputError("estimator_names must name at least one estimator")
    for name in names:
        check_table_estimator(scenario, name)
        if name not in catch_estimators(scenario):
            raise InvalidInputError(f"estimator_names: each must be one of {', '.join(catch_estimators(scenario))}, "
                                    f"got {name!r}")
    if isinstance(n_throws, bool) or not isinstance(n_throws, int) or n_throws < 1:
        raise InvalidInputError(f"n_throws must be an integer >= 1, got {n_throws!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InvalidInputError(f"seed must be a non-negative integer, got {seed!r}")
    if not (latency_s >= 0.0 and latency_s < float("inf")):
        raise InvalidInputError(f"latency_s must be finite and >= 0, got {latency_s!r}")
    if mode not in ("render", "analytic"):
        raise InvalidInputError(f"mode must be 'render' or 'analytic', got {mode!r}")
    desc = f"catch {scenario.name} with {', '.join(names)}"
    if render_once and mode == "render":
        fn_shared = functools.partial(_catch_shared, scenario, int(seed), float(latency_s), tuple(names))
        per_throw = parallel_map(fn_shared, list(range(n_throws)), executor=executor, chunk_size=chunk_size,
                                 progress=progress, desc=desc + " (rendered once)", unit="throw")
        return {name: tuple(results[e] for results in per_throw) for e, name in enumerate(names)}
    items = [(name, i, keep_first_images and i == 0)
             for e, name in enumerate(names) for i in range(n_throws)]
    fn = functools.partial(_catch_one, scenario, int(seed), mode, float(latency_s))
    results = parallel_map(fn, items, executor=executor, chunk_size=chunk_size, progress=progress, desc=desc,
                           unit="throw")
    return {name: tuple(results[e * n_throws:(e + 1) * n_throws]) for e, name in enumerate(names)}
