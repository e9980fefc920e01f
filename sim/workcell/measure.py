"""Measuring a network of Jacobians in the workcell: the grid of nodes and their probes.

Valencia 1996, section 2 (eq. 12) and section 4: "positioning the tip of the
robot arm at each of a series of points, distributed all over the workspace in
a network. Once the tip of the arm is positioned at each point the measurements
of the visual derivatives with respect to each cartesian coordinate are made by
moving the arm for a small distance in each direction, (x, y, z), and taking
images where the end point will have to be localised."

`measure_grid` does that over a `GridSpec` (default the paper's 5 x 17 x 8
nodes at 5 cm, 250 x 800 mm footprint, probes of +-15 mm along x, y and z:
6 probes, central differences). Every move uses the inverse kinematics of the
APPROXIMATE arm model (`ArmGeometry.perturbed`: link lengths +-2 %, a 2 mm
column offset), so the arm lands a few millimetres off the Cartesian grid, and
each move adds the joints' repeatability noise. The recorded motor coordinates
are the commanded ones, the visual coordinates are what the cameras saw: that
is all `GridSamples` holds. The true Cartesian positions the arm reached are
returned beside it (`WorkcellMeasurement.node_p_world`), for evaluation only.
With ``seed=`` every node draws its noise from its own generator (`item_rng`:
the run's seed and the node's index), so the nodes can be measured on workers
(``executor=``, `estim.parallel`), each task in a workcell of its own, with the
same result for any number of workers and any chunking; ``rng=`` is one
generator drawn from node after node, in a plain loop. (The workcell as the plant
q -> c of `estim.jacnet.position` is `sim.workcell.plant.WorkcellPlant`.)
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from estim.errors import GeometryError, InvalidInputError
from estim.jacnet.analytic import grid_points
from estim.jacnet.samples import GridSamples
from estim.parallel import ExecutorSpec, check_executor, executor_scope, parallel_map
from estim.typing import FloatArray, NDArray
from estim.validation import as_float_array, as_positive
from sim.workcell.arm import ArmGeometry
from sim.workcell.cell import Mode, Workcell, check_mode
from sim.workcell.plant import check_rng

__all__ = ["GridSpec", "WorkcellMeasurement", "item_rng", "measure_grid", "node_seed"]


@dataclass(frozen=True)
class GridSpec:
    """The Cartesian measuring grid (Valencia 1996, section 4).

    Parameters
    ----------
    shape : (nx, ny, nz)
        Nodes along world x, y, z (default 5 x 17 x 8 = 680).
    spacing_m : float
        Node spacing [m] (default 0.05).
    origin_world : (float, float, float)
        Node (0, 0, 0) [m]. Default (0.25, -0.4, 0.05): x in [0.25, 0.45],
        y in [-0.4, 0.4], z in [0.05, 0.40] m.
    probe_m : float
        Probe displacement h along x, y and z [m] (default 0.015).
    central : bool
        True: 6 probes at +-h (central differences); False: 3 at +h (the paper's eq. 12).
    """

    shape: tuple[int, int, int] = (5, 17, 8)
    spacing_m: float = 0.05
    origin_world: tuple[float, float, float] = (0.25, -0.4, 0.05)
    probe_m: float = 0.015
    central: bool = True

    def __post_init__(self) -> None:
        try:
            shape = tuple(int(s) for s in self.shape)
        except (TypeError, ValueError):
            raise InvalidInputError(f"GridSpec.shape must be three positive integers, got {self.shape!r}") from None
        if len(shape) != 3 or min(shape) < 1 or shape != tuple(self.shape):
            raise InvalidInputError(f"GridSpec.shape must be three positive integers, got {self.shape!r}")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "spacing_m", as_positive(self.spacing_m, "GridSpec.spacing_m"))
        object.__setattr__(self, "probe_m", as_positive(self.probe_m, "GridSpec.probe_m"))
        o = as_float_array(self.origin_world, "GridSpec.origin_world", (3,))
        object.__setattr__(self, "origin_world", tuple(float(v) for v in o))

    @property
    def n_nodes(self) -> int:
        return int(np.prod(self.shape))

    def points(self) -> tuple[FloatArray, NDArray[np.int64]]:
        """Node positions (N, 3) [m] and grid indices (N, 3), C order (iz fastest)."""
        return grid_points(self.shape, self.spacing_m, self.origin_world)

    def probe_steps(self) -> FloatArray:
        """Probe displacements (K, 3) [m]: +h x, +h y, +h z (then -h x, -h y, -h z if central)."""
        h = self.probe_m
        return np.vstack([h * np.eye(3), -h * np.eye(3)]) if self.central else h * np.eye(3)

    def targets(self) -> FloatArray:
        """Cartesian targets (N, 1 + K, 3) [m]: each node, then its probes."""
        p, _ = self.points()
        steps = np.concatenate([np.zeros((1, 3)), self.probe_steps()])
        return p[:, None, :] + steps[None]


@dataclass(frozen=True, eq=False)
class WorkcellMeasurement:
    """A measured grid: the network's samples and, apart, the truth for evaluation.

    Attributes
    ----------
    samples : GridSamples
        (node_c_px (N, dv), node_q (N, 3), probe_c_px (N, K, dv), probe_q (N, K, 3), grid_index (N, 3)):
        commanded motor coordinates and seen visual coordinates only.
    node_p_world, probe_p_world : arrays, shapes (N, 3), (N, K, 3)
        True end-point positions the arm actually reached [m] (never in `samples`).
    target_world : array, shape (N, 1 + K, 3)
        The Cartesian points aimed at with the approximate model [m].
    node_angle_rad : array, shape (N, 2)
        Image angle of the LED line at each node in (left, right) [rad].
    dropped : int array, shape (M,)
        Grid nodes (row numbers of `grid.points()`) left out because a pose was not visible.
    grid : GridSpec
    mode : "analytic" | "rendered"
    """

    samples: GridSamples
    node_p_world: FloatArray
    probe_p_world: FloatArray
    target_world: FloatArray
    node_angle_rad: FloatArray
    dropped: NDArray[np.int64]
    grid: GridSpec
    mode: str

    def __post_init__(self) -> None:
        for name in ("node_p_world", "probe_p_world", "target_world", "node_angle_rad", "dropped"):
            getattr(self, name).setflags(write=False)


def node_seed(seed: int | Sequence[int]) -> tuple[int, ...]:
    """The entropy ``(s, ...)`` of a seed given as an int or a sequence of non-negative ints.

    Item ``i`` of a seeded run draws from ``numpy.random.default_rng([*node_seed(seed), i])``
    (`measure_grid`, the Table I runs of `sim.jacnet_experiments`).
    """
    parts = (seed,) if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) else seed
    try:
        out = tuple(parts)  # type: ignore[arg-type]
    except TypeError:
        out = ()
    if not out or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0 for v in out):
        raise InvalidInputError(f"seed must be a non-negative integer or a sequence of them, got {seed!r}")
    return tuple(int(v) for v in out)


def item_rng(seed: tuple[int, ...], index: int) -> np.random.Generator:
    """The generator of item `index` of a run seeded with `seed` (`node_seed`): its own stream."""
    return np.random.default_rng([*seed, int(index)])


@dataclass(frozen=True)
class _NodeResult:
    """One measured node: c (1 + K, dv), true end points (1 + K, 3), LED angles (2,), or what was missing."""

    c: FloatArray
    p_true: FloatArray
    angles: FloatArray
    missing: tuple[int, str] | None  # (pose j, reason): not visible


def _measure_node(workcell: Workcell, q_cmd: FloatArray, mode: str, rng: np.random.Generator | None
                  ) -> _NodeResult:
    """Move to each pose of one node (its centre, then its probes) and observe (`measure_grid`).

    The first pose that is not visible ends the node (no further draws from `rng`).
    """
    k1, dv = q_cmd.shape[0], workcell.dim_visual
    c = np.full((k1, dv), np.nan)
    p_true = np.full((k1, 3), np.nan)
    angles = np.full(2, np.nan)
    for j in range(k1):
        workcell.move(q_cmd[j], rng)
        obs = workcell.observe(mode, rng)  # type: ignore[arg-type]
        if not obs.visible:
            return _NodeResult(c, p_true, angles, (j, obs.reason))
        c[j] = obs.c_px
        p_true[j] = workcell.tool_position()
        if j == 0:
            angles[:] = obs.angle_rad
    return _NodeResult(c, p_true, angles, None)


def _measure_nodes_task(make_workcell: Callable[[], Workcell], mode: str, seed: tuple[int, ...],
                        chunk: list[tuple[int, FloatArray]]) -> list[_NodeResult]:
    """One task (on a worker): a workcell of its own, built here and never pickled, and the chunk's nodes,
    node i drawing from ``item_rng(seed, i)``."""
    with make_workcell() as cell:
        return [_measure_node(cell, q, mode, item_rng(seed, i)) for i, q in chunk]


def measure_grid(
    workcell: Workcell | Callable[[], Workcell],
    grid: GridSpec | None = None,
    mode: Mode = "analytic",
    *,
    rng: np.random.Generator | None = None,
    seed: int | Sequence[int] | None = None,
    approx: ArmGeometry | None = None,
    on_missing: str = "raise",
    progress: bool = True,
    executor: ExecutorSpec = None,
    chunk_size: int | None = None,
) -> WorkcellMeasurement:
    """Measure the nodes and probes of `grid` in `workcell` (Valencia 1996, sections 2 and 4).

    Parameters
    ----------
    workcell : Workcell or callable
        The workcell, or a picklable function of no arguments that builds it (such as
        ``functools.partial(Workcell, cameras, sigma_px=0.3)``): needed to run on
        workers, where each task builds its own workcell (a pybullet client is never
        pickled). A workcell built here from the function is closed at the end.
    grid : GridSpec, optional
        Default: the paper's 5 x 17 x 8 grid with +-15 mm probes.
    mode : "analytic" | "rendered"
        How the end point is seen (`sim.workcell.cell`). Rendered is the paper's
        LED on/off differencing; analytic projects the LED centres (+ pixel noise).
    rng : numpy.random.Generator
        One generator for the repeatability and pixel noise of every node in turn
        (a plain loop only). Give this or `seed` (one is required unless both noises
        are zero).
    seed : int or sequence of int
        Node i (its row in ``grid.points()``) draws from its own generator
        ``numpy.random.default_rng([*seed, i])`` (`item_rng`), so the result is the
        same for any executor and any chunking.
    approx : ArmGeometry, optional
        The approximate model whose inverse kinematics moves the arm; default
        ``workcell.geometry.perturbed()`` (links +2 % / -2 %, column +2 mm).
    on_missing : "raise" | "drop"
        A node or probe that a camera cannot see: raise `GeometryError`, or
        leave that node out (listed in `WorkcellMeasurement.dropped`).
    progress : bool
        Show a tqdm progress bar.
    executor : ExecutorSpec
        Where the nodes are measured (`estim.parallel`): None (a plain loop here), a
        number of workers, a scheduler address, a `dask.distributed.Client` or a
        `concurrent.futures.Executor`. Anything but a plain loop needs `seed` and a
        `workcell` function.
    chunk_size : int, optional
        Nodes per task (default: `estim.parallel.parallel_map`'s).

    Returns
    -------
    WorkcellMeasurement

    Raises
    ------
    GeometryError
        If a target is out of the approximate arm's reach or joint limits, or
        (with ``on_missing="raise"``) not visible, naming the point.
    """
    make_workcell = None if isinstance(workcell, Workcell) else workcell
    if make_workcell is not None and not callable(make_workcell):
        raise InvalidInputError("workcell must be a sim.workcell.Workcell or a function that builds one, got "
                                f"{type(workcell).__name__}")
    grid = GridSpec() if grid is None else grid
    if not isinstance(grid, GridSpec):
        raise InvalidInputError(f"grid must be a GridSpec, got {type(grid).__name__}")
    mode = check_mode(mode)
    if on_missing not in ("raise", "drop"):
        raise InvalidInputError(f"on_missing must be 'raise' or 'drop', got {on_missing!r}")
    if rng is not None and seed is not None:
        raise InvalidInputError("give rng (one generator for all nodes) or seed (one per node), not both")
    seeds = None if seed is None else node_seed(seed)
    check_executor(executor)
    with contextlib.ExitStack() as stack:
        if make_workcell is not None:
            cell = make_workcell()
            if not isinstance(cell, Workcell):
                raise InvalidInputError(f"the workcell function must return a sim.workcell.Workcell, got "
                                        f"{type(cell).__name__}")
            stack.callback(cell.close)
        else:
            cell = workcell  # type: ignore[assignment]
        approx = cell.geometry.perturbed() if approx is None else approx
        if not isinstance(approx, ArmGeometry):
            raise InvalidInputError(f"approx must be an ArmGeometry, got {type(approx).__name__}")
        noisy = not cell.repeatability.is_zero or (mode == "analytic" and cell.sigma_px > 0)
        if seeds is None:
            check_rng(rng, noisy, "the workcell has repeatability or pixel noise; or give seed")

        targets = grid.targets()  # (N, 1 + K, 3)
        n, k1 = targets.shape[:2]
        # inverse kinematics of the approximate model (raises on unreachable points, naming them)
        q_cmd = approx.inverse_kinematics(targets.reshape(-1, 3), cell.gripper_yaw_rad).reshape(n, k1, 3)
        _, grid_index = grid.points()
        desc = f"measure {grid.shape[0]}x{grid.shape[1]}x{grid.shape[2]} ({mode})"
        ex = stack.enter_context(executor_scope(executor))
        if ex is None:
            nodes = []
            for i in tqdm(range(n), desc=desc, unit="node", disable=not progress):
                node_rng = rng if seeds is None else item_rng(seeds, i)
                nodes.append(_measure_node(cell, q_cmd[i], mode, node_rng))
                if nodes[-1].missing is not None and on_missing == "raise":
                    break
        else:
            if seeds is None or make_workcell is None:
                raise InvalidInputError("measuring on workers needs seed= (a generator per node, not one rng) "
                                        "and workcell as a function that builds it (each task builds its own)")
            task = functools.partial(_measure_nodes_task, make_workcell, mode, seeds)
            nodes = parallel_map(task, [(i, q_cmd[i]) for i in range(n)], executor=ex, chunk_size=chunk_size,
                                 batched=True, progress=progress, desc=desc, unit="node")
    dv = cell.dim_visual
    c = np.full((n, k1, dv), np.nan)
    p_true = np.full((n, k1, 3), np.nan)
    angles = np.full((n, 2), np.nan)
    keep = np.ones(n, dtype=bool)
    for i, node in enumerate(nodes):
        if node.missing is not None:
            if on_missing == "raise":
                j, reason = node.missing
                what = "node" if j == 0 else f"probe {j - 1} of node"
                raise GeometryError(f"{what} {i} (grid index {grid_index[i].tolist()}, target "
                                    f"{np.round(targets[i, j], 4).tolist()} m) is not visible: {reason}")
            keep[i] = False
            continue
        c[i], p_true[i], angles[i] = node.c, node.p_true, node.angles
    if not keep.any():
        raise GeometryError("no node of the grid was visible in both cameras")
    samples = GridSamples(c[keep, 0], q_cmd[keep, 0], c[keep, 1:], q_cmd[keep, 1:], grid_index=grid_index[keep])
    return WorkcellMeasurement(
        samples=samples, node_p_world=p_true[keep, 0], probe_p_world=p_true[keep, 1:], target_world=targets[keep],
        node_angle_rad=angles[keep], dropped=np.flatnonzero(~keep).astype(np.int64), grid=grid, mode=mode)
