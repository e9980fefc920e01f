"""`design_rig`: the camera poses that minimise the crossing bound, under the design's constraints.

Each camera is parametrised by its centre (inside the mounting region's box) and
a look-at target (inside the sampled flights' bounding box grown by
`TARGET_GROW_M`), with image up towards world +z (no roll: a roll only turns the
image about the optical axis, which changes which frames stay inside the image
but not the bound of a ball well inside it). 6 N parameters in all.

The optimiser is scipy's `differential_evolution`, for four reasons: scipy is
already a dependency (CMA-ES would add the `cma` package for no gain at 12 to 18
parameters); it takes box bounds natively, which is exactly this
parametrisation; it evaluates a whole population in one call
(``vectorized=True``), and the bound is computed for all candidates in one numpy
pass (`estim.design.objective`); and it is reproducible from a
`numpy.random.Generator`. The constraints enter as an exact (L1) penalty on the
scaled violations (`Margins.violation`) with weight `PENALTY`, which keeps a
feasible minimum feasible. Several independent starts (`n_starts`, each its own
child of the seed) guard against a population that settles in one basin (a
feasible reference rig joins each first population, so that the design is
never worse than it); the
best is then polished by SLSQP with the constraints as explicit inequalities and
the objective's finite-difference gradient, and the polish is kept only when it
stays feasible and improves the objective.

The objective is scaled by a reference value (the reference rig's objective when
one is given), so that the penalty weight means the same for every scenario.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import differential_evolution, minimize
from tqdm import tqdm

from estim.ballistic.models import DEFAULT_G
from estim.design.constraints import InfeasibleDesignError, Margins, Region, infeasible_message, margins
from estim.design.objective import (
    OBJECTIVES,
    bound_covariances,
    cameras_arrays,
    look_at_rotations,
    objective_values,
    rig_geometry,
)
from estim.design.problem import CameraIntrinsics, DesignProblem
from estim.errors import InvalidInputError
from estim.geometry.camera import Camera, Rig
from estim.geometry.plane import Plane
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_choice, as_float, as_int

__all__ = ["FEASIBLE_TOL", "PENALTY", "TARGET_GROW_M", "RigDesign", "RigEvaluation", "design_rig", "evaluate_rig"]

PENALTY = 10.0        # weight of a unit of scaled violation against the scaled objective
TARGET_GROW_M = 0.5   # [m] the look-at targets' box: the flights' bounding box grown by this
FEASIBLE_TOL = 1e-6  # a margin may fall this far below 0 (in units of its requirement: 10 px, 1 m)


@dataclass(frozen=True)
class RigEvaluation:
    """One rig's objective and constraint margins on a `DesignProblem`.

    Attributes
    ----------
    objective : float
        The objective (for ``margin``: the expected catch margin [m]; else the
        expected in-plane crossing standard deviation [m]).
    per_throw_m : array, shape (T,)
        sqrt(trace) of each throw's in-plane crossing bound [m] (the objective's frames).
    margins : dict
        Constraint name -> margin per camera (`estim.design.constraints`).
    feasible : bool
        Every margin >= -`FEASIBLE_TOL` times its requirement.
    """

    objective: float
    per_throw_m: FloatArray
    margins: dict[str, list[float]]
    feasible: bool


@dataclass(frozen=True)
class RigDesign:
    """The designed rig and how it was found.

    Attributes
    ----------
    cameras : tuple of Camera
    objective_name : str
    design : RigEvaluation
    reference : RigEvaluation or None
        The reference rig's evaluation on the same problem, when one was given.
    start_objectives : tuple of float
        The best (penalised, scaled) value of each start, in order.
    n_evaluations : int
        Rig evaluations over all starts and the polish.
    polished : bool
        Whether the SLSQP polish improved the best start.
    """

    cameras: tuple[Camera, ...]
    objective_name: str
    design: RigEvaluation
    reference: RigEvaluation | None
    start_objectives: tuple[float, ...]
    n_evaluations: int
    polished: bool
    region: Region = field(repr=False)

    @property
    def rig(self) -> Rig:
        return Rig(self.cameras)


def evaluate_rig(problem: DesignProblem, cameras: Sequence[Camera], region: Region, objective: str = "decision", *,
                 catch_radius_m: float | None = None, min_margin_px: float = 10.0, min_distance_m: float = 1.0,
                 min_angle_deg: float = 5.0) -> RigEvaluation:
    """The objective and the margins of a given rig (e.g. a scenario's own, any orientation)."""
    cameras = tuple(cameras)
    if len(cameras) != problem.n_cameras:
        raise InvalidInputError(f"the rig has {len(cameras)} cameras, the problem {problem.n_cameras}")
    R, c = cameras_arrays(cameras)
    geo = rig_geometry(problem, R, c)
    value = float(objective_values(problem, geo, objective, catch_radius_m)[0])
    frames = np.ones_like(problem.decision_frames) if objective == "final" else problem.decision_frames
    C = bound_covariances(problem, geo, frames)[0]
    m = margins(problem, geo, c, region, min_margin_px=min_margin_px, min_distance_m=min_distance_m,
                min_angle_deg=min_angle_deg)
    feasible = bool(m.scaled()[0].min() >= -FEASIBLE_TOL)
    return RigEvaluation(-value if objective == "margin" else value, np.sqrt(np.trace(C, axis1=-2, axis2=-1)),
                         m.of(0), feasible)


class _Search:
    """The penalised, scaled objective of a parameter matrix, counting evaluations: the objective on
    `scored` (the first throws), the margins on every throw of `problem`."""

    def __init__(self, problem: DesignProblem, scored: DesignProblem, region: Region, objective: str,
                 catch_radius_m: float | None, requirements: dict[str, float], scale: float) -> None:
        self.problem, self.scored, self.region, self.objective = problem, scored, region, objective
        self.catch_radius_m, self.requirements = catch_radius_m, requirements
        self.scale = scale
        self.n_evaluations = 0
        lo = problem.flight_samples.min(axis=0) - TARGET_GROW_M
        hi = problem.flight_samples.max(axis=0) + TARGET_GROW_M
        n = problem.n_cameras
        self.bounds = list(zip(np.tile(np.r_[region.lo_m, lo], n), np.tile(np.r_[region.hi_m, hi], n)))

    def poses(self, X: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Centres and R_cam_world of parameter rows X (P, 6 N)."""
        P = X.reshape(X.shape[0], self.problem.n_cameras, 6)
        return P[..., :3], look_at_rotations(P[..., :3], P[..., 3:])

    def parts(self, X: FloatArray) -> tuple[FloatArray, Margins]:
        """The scaled objective (P,) and the margins of parameter rows X (P, 6 N)."""
        out_f, out_m = [], []
        chunk = max(1, int(2e6 // (self.problem.n_throws * self.problem.t_s.size * self.problem.n_cameras)))
        for s in range(0, X.shape[0], chunk):
            centres, R = self.poses(X[s:s + chunk])
            geo = rig_geometry(self.scored, R, centres)
            out_f.append(objective_values(self.scored, geo, self.objective, self.catch_radius_m) / self.scale)
            if self.scored is not self.problem:
                geo = rig_geometry(self.problem, R, centres, with_info=False)
            out_m.append(margins(self.problem, geo, centres, self.region, **self.requirements))
        self.n_evaluations += X.shape[0]
        return np.concatenate(out_f), Margins.concatenate(out_m)

    def penalised(self, X_T: FloatArray) -> FloatArray:
        """differential_evolution's vectorised call: X_T (6 N, P) -> (P,)."""
        X = np.atleast_2d(np.asarray(X_T).T)
        f, m = self.parts(X)
        return f + PENALTY * m.violation()

    def parameters_of(self, cameras: Sequence[Camera]) -> FloatArray:
        """The parameter row (6 N,) closest to a given rig: each centre clipped into the region's box, its
        target the point of its optical axis nearest the flights' centroid, clipped into the targets' box."""
        lo, hi = np.array(self.bounds).T
        centroid = self.problem.flight_samples.mean(axis=0)
        rows = []
        for cam in cameras:
            c, axis = cam.T_world_cam[:3, 3], cam.T_world_cam[:3, 2]
            rows.append(np.r_[c, c + axis * max(float((centroid - c) @ axis), 0.1)])
        return np.clip(np.concatenate(rows), lo, hi)

    def scaled_margins(self, x: FloatArray) -> FloatArray:
        """Every margin, each scaled to its requirement (SLSQP's inequalities, >= 0)."""
        return self.parts(x[None])[1].scaled()[0]


def design_rig(
    intrinsics: Sequence[CameraIntrinsics],
    t_s: ArrayLike,
    states: ArrayLike,
    plane: Plane,
    *,
    sigma_px: float,
    region: Region,
    g: float = DEFAULT_G,
    drag_k_per_m: float = 0.0,
    objective: str = "decision",
    reaction_s: float = 0.0,
    catch_radius_m: float | None = None,
    ball_radius_m: float = 0.0,
    min_margin_px: float = 10.0,
    min_distance_m: float = 1.0,
    min_angle_deg: float = 5.0,
    reference: Sequence[Camera] | None = None,
    seed: int = 0,
    objective_throws: int | None = None,
    n_starts: int = 3,
    maxiter: int = 300,
    popsize: int = 15,
    polish: bool = True,
    progress: bool = False,
) -> RigDesign:
    """Poses for N cameras that minimise `objective` over the sampled throws, inside the constraints.

    Parameters
    ----------
    intrinsics : sequence of CameraIntrinsics, length N >= 1
        What each camera keeps (K, image size, name).
    t_s : array, shape (F,)
        Frame times [s] at which every throw is seen.
    states : array, shape (T, 6)
        Each sampled throw's true [p_world, v_world] at ``t_s[0]`` [m, m/s].
    plane : Plane
        The catch plane.
    sigma_px : float
        Pixel noise [px].
    region : Region
        Where the camera centres may go.
    g, drag_k_per_m : float
        The motion model [m/s^2], [1/m] (drag known).
    objective : {"decision", "final", "margin"}
        `estim.design.objective`: the bound at the decision time (frames up to
        ``t_cross - reaction_s``), the bound from every frame, or the catch margin.
    reaction_s : float
        Latency plus the arm's move [s] before each crossing (the decision time).
    catch_radius_m : float, optional
        The cup's radius less the ball's [m] (the margin objective).
    ball_radius_m : float
        The ball's radius [m] (its image disc keeps the pixel margin).
    min_margin_px, min_distance_m : float
        The ball's image inside every image by this much [px]; the camera centres this far from
        every flight and crossing point [m].
    min_angle_deg : float
        In every frame two cameras see the ball from directions at least this far apart [deg]
        (`estim.design.constraints`: the estimators' triangulated start needs it; 0 turns it off;
        ignored for one camera).
    reference : sequence of Camera, optional
        A rig to evaluate on the same problem (the scenario's own); it scales the objective and,
        when feasible, joins every start's first population (as look-at parameters).
    seed : int
        Seeds every start (the result is a function of the inputs and the seed).
    objective_throws : int, optional
        Score candidates on the first this many throws only (a cheaper search); the constraints
        hold for every throw, and the result is evaluated on every throw.
    n_starts, maxiter, popsize : int
        Independent differential-evolution runs, their generations and population factor.
    polish : bool
        Polish the best start with SLSQP.
    progress : bool
        A tqdm bar over the starts' generations (each start may stop early, at convergence).

    Raises
    ------
    InvalidInputError
        N = 0, intrinsics of the wrong shape, a bad objective or option.
    InfeasibleDesignError
        No start found a pose that satisfies every constraint: the message names the
        constraint, the camera and by how much.
    """
    objective = as_choice(objective, "objective", OBJECTIVES)
    seed = as_int(seed, "seed", min=0)
    n_starts = as_int(n_starts, "n_starts", min=1)
    maxiter = as_int(maxiter, "maxiter", min=1)
    popsize = as_int(popsize, "popsize", min=2)
    min_margin_px = as_float(min_margin_px, "min_margin_px", min=0.0)
    min_distance_m = as_float(min_distance_m, "min_distance_m", min=0.0)
    min_angle_deg = as_float(min_angle_deg, "min_angle_deg", min=0.0, max=90.0)
    if not isinstance(region, Region):
        raise InvalidInputError(f"region must be an estim.design.Region, got {type(region).__name__}")
    if objective == "margin":
        catch_radius_m = as_float(catch_radius_m, "catch_radius_m", positive=True) if catch_radius_m is not None \
            else None
        if catch_radius_m is None:
            raise InvalidInputError("the margin objective needs catch_radius_m (the cup's radius less the ball's)")
    problem = DesignProblem(intrinsics, t_s, states, plane, sigma_px=sigma_px, g=g,
                            drag_k_per_m=drag_k_per_m, reaction_s=reaction_s, ball_radius_m=ball_radius_m)
    requirements = {"min_margin_px": min_margin_px, "min_distance_m": min_distance_m, "min_angle_deg": min_angle_deg}
    kw = {"catch_radius_m": catch_radius_m, **requirements}
    ref = None if reference is None else evaluate_rig(problem, reference, region, objective, **kw)
    scale = max(abs(ref.objective), 1e-4) if ref is not None else 1e-3
    scored = problem if objective_throws is None else problem.first_throws(objective_throws)
    search = _Search(problem, scored, region, objective, catch_radius_m, requirements, scale)
    # a feasible reference rig joins every start's first population: the design is never worse than it
    x0 = search.parameters_of(reference) if ref is not None and ref.feasible else None
    starts = []
    with tqdm(total=n_starts * maxiter, desc="design", unit="gen", disable=not progress) as bar:

        def generation_done(*_: object, **__: object) -> None:
            # Returns None on purpose: a callback returning True stops differential_evolution,
            # and tqdm's update returns True whenever it redraws.
            bar.update(1)

        for i, child in enumerate(np.random.SeedSequence(seed).spawn(n_starts)):
            res = differential_evolution(search.penalised, search.bounds, maxiter=maxiter, popsize=popsize, tol=1e-8,
                                         rng=np.random.default_rng(child), polish=False, vectorized=True,
                                         updating="deferred", init="latinhypercube", x0=x0,
                                         callback=generation_done)
            bar.update((i + 1) * maxiter - bar.n)               # a start that converged early
            starts.append((float(res.fun), np.asarray(res.x)))
    best_f, best_x = min(starts, key=lambda s: s[0])
    polished = False
    if polish:
        polished, best_x = _polish(search, best_x, best_f)
    _, m = search.parts(best_x[None])
    if search.scaled_margins(best_x).min() < -FEASIBLE_TOL:
        raise InfeasibleDesignError(infeasible_message(m, 0, requirements, [c.name for c in problem.intrinsics],
                                                       FEASIBLE_TOL))
    centres, targets = best_x.reshape(-1, 6)[:, :3], best_x.reshape(-1, 6)[:, 3:]
    cameras = tuple(ci.camera(c, t) for ci, c, t in zip(problem.intrinsics, centres, targets))
    design = evaluate_rig(problem, cameras, region, objective, **kw)
    return RigDesign(cameras, objective, design, ref, tuple(s[0] for s in starts), search.n_evaluations, polished,
                     region)


def _polish(search: _Search, x0: FloatArray, f0: float) -> tuple[bool, FloatArray]:
    """SLSQP from the best start with the margins as inequalities; kept only if feasible and better."""
    lo, hi = np.array(search.bounds).T

    def f(x: FloatArray) -> float:
        return float(search.parts(x[None])[0][0])

    res = minimize(f, x0, method="SLSQP", bounds=list(zip(lo, hi)),
                   constraints=[{"type": "ineq", "fun": search.scaled_margins}], options={"maxiter": 100})
    x = np.clip(res.x, lo, hi)
    ok = bool(np.all(search.scaled_margins(x) >= -FEASIBLE_TOL)) and f(x) < f0 - 1e-12
    return (True, x) if ok else (False, x0)
