"""Uneven frame times: a camera whose frames are not exposed on a fixed clock, as video's are not.

Broadcast and webcam video is stamped at uneven times: a frame late or early by a fraction of
its period, and some frames missing (the scenario's ``dropout_probability``). Here frame k of a
scenario of period T is exposed at

    t_k = k T + u_k,    u_k uniform in [-j T, +j T]  (j = `jitter`, below 1/2: the order is kept)

rounded to the world's physics step. The flight is simulated once with a frame at every physics
step (the same steps as the scenario's own frames: `ThrowWorld.substeps_for`), and frame k is
that one at t_k, so every frame's truth is the world's own at its time, not an interpolation.
The detections of the dense flight are independent per frame, so the frames kept carry the
scenario's noise, dropouts and outliers unchanged.

Analytic detections only: a rendered flight would render every physics step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence

import numpy as np

from estim.errors import InvalidInputError
from estim.validation import as_float
from sim.generate import PHYSICS_HZ, check_generation, iter_throws
from sim.scenario import Scenario
from sim.table_tennis.truth import TableTennisThrow
from sim.world import substeps_per_frame

MAX_JITTER = 0.45       # of the frame period: below 1/2, so that two frames never swap
JITTER_SEED_TAG = 0x57A    # the jitter's generator: SeedSequence((seed, tag)), apart from the throws' own


def check_jitter(jitter: object) -> float:
    """`jitter` as a fraction of the frame period in [0, `MAX_JITTER`], or a clear error."""
    return as_float(jitter, "stamp jitter (a fraction of the frame period)", min=0.0, max=MAX_JITTER)


def substeps_of(scenario: Scenario) -> int:
    """Physics steps per frame of `scenario` in the simulator's world (`sim.world.substeps_per_frame`)."""
    return substeps_per_frame(PHYSICS_HZ, scenario.frame_period_s)


def dense_scenario(scenario: Scenario) -> Scenario:
    """`scenario` with a frame at every physics step over the same span (the same steps)."""
    m = substeps_of(scenario)
    return dataclasses.replace(scenario, frame_period_s=scenario.frame_period_s / m,
                               n_frames=(scenario.n_frames - 1) * m + 1)


def uneven_frames(n_frames: int, substeps: int, jitter: float, rng: np.random.Generator) -> np.ndarray:
    """Indices (M,) into the dense flight of frames k = 0..n_frames-1 exposed at k T + u_k (module
    docstring), in time order; two frames that round to one physics step are one frame."""
    shift = np.rint(rng.uniform(-jitter, jitter, n_frames) * substeps).astype(np.int64)
    last = (n_frames - 1) * substeps
    return np.unique(np.clip(np.arange(n_frames) * substeps + shift, 0, last))


def at_frames(throw: TableTennisThrow, idx: np.ndarray) -> TableTennisThrow:
    """The throw seen at its frames `idx` only (the per-frame truth and detections; the rest whole)."""
    per_frame = {"t_s": throw.t_s[idx], "uv_px": throw.uv_px[idx], "p_world_true": throw.p_world_true[idx],
                 "v_world_true": throw.v_world_true[idx], "spin_world_true": throw.spin_world_true[idx]}
    return dataclasses.replace(throw, **per_frame, images=None)


def iter_uneven_throws(scenario: Scenario, seed: int, n_throws: int, jitter: float,
                       mode: str | None = None,
                       throw_indices: Sequence[int] | None = None) -> Iterator[TableTennisThrow]:
    """The throws of `iter_throws(scenario, seed, n_throws)` (the same releases, spins and bounces),
    each seen at uneven frame times of `jitter` (module docstring); `throw_indices` picks a subset,
    a throw the same, with the same stamps, whichever subset it is made in."""
    jitter = check_jitter(jitter)
    if (mode or scenario.noise.mode) != "analytic":
        raise InvalidInputError("uneven frame times take analytic detections (--analytic): a rendered flight "
                                "would render every physics step")
    if scenario.table is None:
        raise InvalidInputError(f"scenario {scenario.name!r} has no table: uneven frame times are for the "
                                "table-tennis scenarios")
    _, seed, n_throws, _ = check_generation(scenario, seed, n_throws, "analytic")
    m = substeps_of(scenario)
    rng = np.random.default_rng(np.random.SeedSequence((seed, JITTER_SEED_TAG)))
    stamps = [uneven_frames(scenario.n_frames, m, jitter, rng) for _ in range(n_throws)]  # every throw's, in order
    picked = range(n_throws) if throw_indices is None else throw_indices
    for i, throw in zip(picked, iter_throws(dense_scenario(scenario), seed, n_throws, "analytic",
                                            throw_indices=throw_indices)):
        yield at_frames(throw, stamps[i])
