"""Make datasets of throws seen by n cameras from a scenario: pybullet physics, then rendered or analytic detections.

Randomness: one `numpy.random.SeedSequence(seed)` is spawned into one child per
throw, and each child into (release, detections). Throw i therefore depends only
on the scenario, the seed and i, not on how many throws are made, and the same
scenario and seed give byte-identical files.
"""

from __future__ import annotations

import functools
import importlib.metadata
import platform
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

import estim
from estim.errors import InvalidInputError
from estim.io import Dataset, Throw
from estim.io.dataset import MAX_THROWS, MAX_TOTAL_FRAMES
from estim.parallel import ExecutorSpec, parallel_map
from estim.validation import as_bool, as_choice, as_int
from sim.analytic import analytic_track, corrupt_track, track_from_images
from sim.scenario import Scenario
from sim.table_tennis.truth import TableTennisThrow
from sim.table_tennis.world import TableTennisFlight, TableTennisWorld
from sim.world import Flight, ThrowWorld, substeps_per_frame

MODES = ("render", "analytic")
MAX_IMAGE_BYTES = 8 * 2**30  # [bytes] of rendered images `make_dataset` keeps in memory
PHYSICS_HZ = 1000.0  # lowest physics rate; each camera frame is split into whole substeps
_PACKAGES = ("estim", "numpy", "scipy", "pybullet", "gtsam", "filterpy", "rerun-sdk")


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape a dataset's bytes."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@dataclass(frozen=True)
class ThrowRngs:
    """The two generators of one throw."""

    release: np.random.Generator
    detections: np.random.Generator


def throw_rngs(seed: int, n_throws: int) -> list[ThrowRngs]:
    """Independent generators per throw, stable in `n_throws` (see the module docstring)."""
    out = []
    for child in np.random.SeedSequence(seed).spawn(n_throws):
        release, detections = child.spawn(2)
        out.append(ThrowRngs(np.random.default_rng(release), np.random.default_rng(detections)))
    return out


def simulate_throw(world: ThrowWorld, scenario: Scenario, rngs: ThrowRngs, mode: str,
                   keep_images: bool) -> Throw:
    """One throw of `scenario` in `world`: release, physics, detections.

    A table-tennis scenario's world is a `TableTennisWorld` and its throws `TableTennisThrow`
    (the spin at the frames, the bounces, the crossing of the hitting plane)."""
    # the spin is drawn after the release, and only when it has a spread
    p0, v0, spin = scenario.throw.sample_release(rngs.release)
    if isinstance(world, TableTennisWorld):
        flight: Flight = world.throw(p0, v0, scenario.frame_period_s, scenario.n_frames, render=(mode == "render"),
                                     spin_radps=spin, plane=scenario.catch_plane)
    else:
        flight = world.throw(p0, v0, scenario.frame_period_s, scenario.n_frames, render=(mode == "render"),
                             spin_radps=spin)
    noise = scenario.noise
    if mode == "render":
        track = track_from_images(flight.images, flight.t_s, scenario.ball.rgb, mode=scenario.render.detection)
        # Rendered centroids carry the renderer's own small error; the scenario's
        # sensor noise, dropouts and outliers are added on top.
        track = corrupt_track(track, scenario.rig, sigma_px=noise.sigma_px,
                              dropout_probability=noise.dropout_probability,
                              outlier_probability=noise.outlier_probability, rng=rngs.detections)
    else:
        track = analytic_track(scenario.rig, flight.p_world, flight.t_s, rngs.detections, sigma_px=noise.sigma_px,
                               dropout_probability=noise.dropout_probability,
                               outlier_probability=noise.outlier_probability)
    fields = dict(t_s=flight.t_s, uv_px=track.uv_px, p_world_true=flight.p_world, v_world_true=flight.v_world,
                  p0_world=np.asarray(p0, float), v0_world=np.asarray(v0, float),
                  images=flight.images if (mode == "render" and keep_images) else None, spin_radps=spin)
    if isinstance(flight, TableTennisFlight):
        return TableTennisThrow(**fields, spin_world_true=flight.spin_world, bounces=flight.bounces,
                                t_plane_s=flight.t_plane_s, p_plane_world=flight.p_plane_world,
                                hit_net=flight.hit_net, floor_bounces=flight.floor_bounces)
    return Throw(**fields)


def make_world(scenario: Scenario, render: bool) -> ThrowWorld:
    """The pybullet world of `scenario` (a `TableTennisWorld` when it has a table), with its
    cameras when `render`."""
    cameras = scenario.rig if render else None
    if scenario.table_spec is not None:
        return TableTennisWorld(scenario.ball, scenario.table_spec, cameras, g=scenario.g, min_physics_hz=PHYSICS_HZ,
                                lighting=scenario.render.lighting)
    return ThrowWorld(scenario.ball, cameras, g=scenario.g, min_physics_hz=PHYSICS_HZ,
                      lighting=scenario.render.lighting)


def check_generation(scenario: Scenario, seed: int, n_throws: int, mode: str | None = None,
                     keep_images: bool = False, *, collect: bool = False) -> tuple[str, int, int, bool]:
    """(mode, seed, n_throws, keep_images) checked before any simulation starts.

    With `collect` (the throws are held in memory, as by `make_dataset`), the total
    number of frames and of image bytes is limited too: a clear `InvalidInputError`
    instead of a long silent run or a raw ``MemoryError``.
    """
    if not isinstance(scenario, Scenario):
        raise InvalidInputError(f"scenario must be a Scenario (see sim.scenario.load_scenario), "
                                f"got {type(scenario).__name__}")
    mode = scenario.noise.mode if mode is None else as_choice(mode, "mode", MODES)
    seed = as_int(seed, "seed", min=0)
    n_throws = as_int(n_throws, "n_throws", min=1, max=MAX_THROWS)
    keep_images = as_bool(keep_images, "keep_images")
    if collect:
        frames = n_throws * scenario.n_frames
        if frames > MAX_TOTAL_FRAMES:
            raise InvalidInputError(f"n_throws x n_frames = {n_throws:,} x {scenario.n_frames:,} = {frames:,} frames, "
                                    f"more than the {MAX_TOTAL_FRAMES:,} a dataset holds")
        if keep_images and mode == "render":
            w, h = scenario.cameras[0].size_px
            image_bytes = frames * len(scenario.cameras) * w * h * 3
            if image_bytes > MAX_IMAGE_BYTES:
                raise InvalidInputError(f"keeping the images of {n_throws:,} throw(s) of {scenario.n_frames:,} frames "
                                        f"needs {image_bytes / 2**30:.1f} GiB, more than "
                                        f"{MAX_IMAGE_BYTES / 2**30:.0f} GiB")
    return mode, seed, n_throws, keep_images


def iter_throws(scenario: Scenario, seed: int, n_throws: int, mode: str | None = None,
                keep_images: bool = False, throw_indices: Sequence[int] | None = None) -> Iterator[Throw]:
    """Simulate the throws one by one (for Monte-Carlo work without holding them all).

    `throw_indices` (each in ``0 .. n_throws - 1``) picks a subset, e.g. one task's share
    of a parallel run; a throw is the same whichever subset it is made in.
    """
    mode, seed, n_throws, keep_images = check_generation(scenario, seed, n_throws, mode, keep_images)
    with make_world(scenario, mode == "render") as world:
        all_rngs = throw_rngs(int(seed), int(n_throws))
        for i in range(n_throws) if throw_indices is None else throw_indices:
            yield simulate_throw(world, scenario, all_rngs[i], mode, keep_images)


def _throw_batch(scenario: Scenario, seed: int, n_throws: int, mode: str, keep_images: bool,
                 throw_indices: list[int]) -> list[Throw]:
    """One task of a parallel `make_dataset`: some throws, in one pybullet world made on the worker."""
    return list(iter_throws(scenario, seed, n_throws, mode, keep_images, throw_indices=throw_indices))


def make_dataset(
    scenario: Scenario,
    seed: int = 0,
    n_throws: int = 1,
    mode: str | None = None,
    *,
    keep_images: bool = False,
    progress: bool | Callable[[int], None] = False,
    executor: ExecutorSpec = None,
) -> Dataset:
    """Simulate `n_throws` throws of `scenario` and collect them in a `Dataset`.

    Parameters
    ----------
    scenario : Scenario
    seed : int
        Determines every random draw (releases, noise, dropouts).
    n_throws : int
    mode : {"render", "analytic"}, optional
        Detections from rendered images or from projection plus noise; the
        scenario's default when None.
    keep_images : bool
        Store the rendered images in the dataset (render mode only).
    progress : bool
        Show a progress bar over throws.
    executor : ExecutorSpec
        Where the throws are simulated (`estim.parallel`): None, a number of workers,
        a scheduler address, a `dask.distributed.Client` or a `concurrent.futures.Executor`.
        Each task makes its own pybullet world; the file's bytes are the same either way.
    """
    mode, seed, n_throws, keep_images = check_generation(scenario, seed, n_throws, mode, keep_images, collect=True)
    if executor is None:
        throws = list(tqdm(iter_throws(scenario, seed, n_throws, mode, keep_images), total=n_throws,
                           desc=f"{scenario.name} throws", unit="throw", disable=not progress or n_throws == 1))
    else:
        throws = parallel_map(functools.partial(_throw_batch, scenario, seed, n_throws, mode, keep_images),
                              range(n_throws), executor=executor, batched=True, progress=bool(progress),
                              desc=f"{scenario.name} throws", unit="throw")
    metadata = {
        "scenario": {"name": scenario.name, "source": scenario.source, "content": scenario.raw},
        "seed": int(seed),
        "mode": mode,
        "images": bool(keep_images and mode == "render"),
        "physics": {"engine": "pybullet", "min_physics_hz": PHYSICS_HZ,
                    "substeps_per_frame": substeps_per_frame(PHYSICS_HZ, scenario.frame_period_s),
                    "integrator": "semi-implicit Euler started as leapfrog (sim/world.py)",
                    "g_mps2": scenario.g},
        "generator": f"estim {estim.__version__} sim.generate.make_dataset",
        **({"table_tennis": {"table": _table_metadata(scenario),
                             "throws": [th.truth_dict() for th in throws if isinstance(th, TableTennisThrow)]}}
           if scenario.table_spec is not None else {}),
        "versions": package_versions(),
    }
    return Dataset(rig=scenario.rig, throws=tuple(throws), metadata=metadata)


def _table_metadata(scenario: Scenario) -> dict[str, object]:
    t = scenario.table_spec
    assert t is not None
    return {"height_m": t.height_m, "size_m": list(t.size_m), "net_height_m": t.net_height_m,
            "net_overhang_m": t.net_overhang_m, "restitution": t.restitution, "friction": t.friction,
            "bounce": "estim.PhysicalBounce applied at contact (sim/table_tennis/world.py)"}
