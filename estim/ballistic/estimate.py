"""`BallisticEstimate`: the value every ballistic estimator returns.

An estimate is immutable: the state [p_world, v_world] at time `t_s` with its
covariance, the model it was estimated with (gravity, drag, spin), the drag
constant k and/or the spin omega when they were estimated (with the joint
covariance `cov_full` of [p, v, (k), (omega)], see `models.ParamLayout`), and
diagnostics. `state_at` and `crossing`
propagate it through the model with first-order covariance.

Through a bounce (a model with an `estim.Table`) an estimate also holds **anchors**: earlier
states of the same layout (the state just before each bounce it saw, or a smoother's first
frame). `state_at(t)` propagates forward from the latest of them at or before t, so that a
time before a bounce is never reached by running a bounce backwards (a rolling bounce
forgets the incoming slip: its inverse is not unique). `bounces` lists each bounce met, with
its time, point and covariance.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from types import MappingProxyType
from typing import Any

import numpy as np

from estim.ballistic.crossing import MAX_HORIZON_S, Crossing, crossing_of_state
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.motion.events import BounceEvent
from estim.errors import InvalidInputError
from estim.geometry.plane import Plane
from estim.typing import FloatArray
from estim.validation import as_float, readonly_copy

BOUNCE_LOOKAHEAD_S = 1.0    # [s] after the estimate's time, `bounces` also predicts
MAX_BOUNCES = 8


@dataclass(frozen=True, eq=False)
class Anchor:
    """An earlier state of an estimate: [p, v, (k), (omega)] `x` and its covariance `cov` at `t_s` [s]."""

    t_s: float
    x: FloatArray
    cov: FloatArray


@dataclass(frozen=True, eq=False)
class Bounce:
    """One bounce of an estimated flight on its table.

    Attributes
    ----------
    t_s : float
        Contact time [s] (track clock).
    p_world : (3,)
        The ball centre at contact [m] (a ball radius above the playing surface).
    cov_p : (3, 3)
        Its covariance [m^2] (first order, through the contact time's uncertainty).
    var_t_s2 : float
        The contact time's variance [s^2].
    v_in_world, v_out_world : (3,)
        Velocities just before and after [m/s].
    spin_in_radps, spin_out_radps : (3,)
        Spins just before and after [rad/s].
    predicted : bool
        After the estimate's time (not yet seen by the frames it used).
    """

    t_s: float
    p_world: FloatArray
    cov_p: FloatArray
    var_t_s2: float
    v_in_world: FloatArray
    v_out_world: FloatArray
    spin_in_radps: FloatArray
    spin_out_radps: FloatArray
    predicted: bool


@dataclass(frozen=True, eq=False)
class BallisticEstimate:
    """A ballistic state estimate.

    Attributes
    ----------
    method : str
        Which estimator made it ("thesis", "lsq", "kf", "ekf", "ukf", "gtsam", ...).
    t_s : float
        Time of the state [s] (track clock, 0 = release).
    mean : array, shape (6,)
        [p_world [m], v_world [m/s]] at `t_s`.
    cov : array, shape (6, 6)
        Its covariance.
    model : BallisticModel
        Gravity, drag and spin used; what was estimated is in `drag_k_per_m`,
        `spin_radps` and `cov_full`.
    drag_k_per_m : float or None
        Estimated drag constant k [1/m] (None when not estimated).
    cov_full : array, shape (d, d) or None
        Joint covariance of [p, v, (k), (omega)] when parameters were estimated
        (d = 7, 9 or 10).
    t_first_s : float
        Time of the first frame the estimate used; `crossing` searches from here.
    n_frames : int
        Frames with at least one detection that were used.
    info : mapping
        Diagnostics. Every backend sets "outliers_rejected" (measurements the
        outlier policy refused or flagged) and "reinitialised" (restarts);
        others e.g. "iterations", "final_error", "nis_mean".
    flags : tuple of str
        Warnings that make the estimate doubtful (e.g. "few_frames", "outliers",
        "inconsistent": a batch solution whose residuals the noise cannot explain).
    spin_radps : array, shape (3,) or None
        Estimated spin omega in world [rad/s] (None when not estimated).
    anchors : tuple of Anchor
        Earlier states, each before a bounce (module docstring); empty without a table.
    time_offsets : estim.ballistic.clock.TimeOffsets or None
        The cameras' clock offsets [s] with their covariance when they were estimated or given
        (``time_offsets=`` of the estimators); None for one shared clock.
    """

    method: str
    t_s: float
    mean: FloatArray
    cov: FloatArray
    model: BallisticModel
    drag_k_per_m: float | None = None
    cov_full: FloatArray | None = None
    t_first_s: float = 0.0
    n_frames: int = 0
    info: Mapping[str, Any] = field(default_factory=dict)
    flags: tuple[str, ...] = ()
    spin_radps: FloatArray | None = None
    anchors: tuple[Anchor, ...] = ()
    time_offsets: Any = None

    def __post_init__(self) -> None:
        mean = readonly_copy(self.mean)
        cov = readonly_copy(self.cov)
        if mean.shape != (6,) or cov.shape != (6, 6):
            raise InvalidInputError(f"BallisticEstimate needs mean (6,) and cov (6, 6), got {mean.shape}, {cov.shape}")
        if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
            raise InvalidInputError(f"BallisticEstimate ({self.method}) has a non-finite mean or covariance")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)
        if self.spin_radps is not None:
            spin = readonly_copy(self.spin_radps)
            if spin.shape != (3,) or not np.isfinite(spin).all():
                raise InvalidInputError(f"spin_radps must be 3 finite numbers, got {self.spin_radps!r}")
            object.__setattr__(self, "spin_radps", spin)
        if self.cov_full is not None:
            full = readonly_copy(self.cov_full)
            if full.shape != (self.layout.dim,) * 2 or self.layout.dim == 6:
                raise InvalidInputError(f"cov_full must be ({self.layout.dim}, {self.layout.dim}) for the estimated "
                                        f"parameters, got {full.shape}")
            object.__setattr__(self, "cov_full", full)
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))
        object.__setattr__(self, "flags", tuple(self.flags))
        anchors = tuple(self.anchors)
        for a in anchors:
            if not isinstance(a, Anchor) or np.shape(a.x) != (self.layout.dim,) or \
                    np.shape(a.cov) != (self.layout.dim,) * 2 or not a.t_s <= self.t_s:
                raise InvalidInputError(f"anchors must be Anchors of ({self.layout.dim},) states before t_s")
        object.__setattr__(self, "anchors", tuple(sorted(anchors, key=lambda a: a.t_s)))

    @classmethod
    def of_checked(cls, method: str, t_s: float, mean: FloatArray, cov: FloatArray, model: BallisticModel,
                    drag_k_per_m: float | None, cov_full: FloatArray | None, t_first_s: float, n_frames: int,
                    info: dict[str, Any], flags: tuple[str, ...],
                    spin_radps: FloatArray | None, anchors: tuple[Anchor, ...] = (),
                    time_offsets: Any = None, *, fresh: bool = False) -> BallisticEstimate:
        """An estimate from values the caller has already checked (finite arrays of the
        right shapes, a fresh `info` dict): what `__post_init__` would store, without its
        checks. The online trackers make one per frame, where the checks cost as much
        as the filter update. `fresh`: the arrays are float64 arrays of the caller's own
        that nothing else holds, kept (made read-only) rather than copied."""
        est = object.__new__(cls)
        arrays = (mean, cov, cov_full, spin_radps)
        if fresh:
            for value in arrays:
                if value is not None:
                    value.flags.writeable = False
        else:
            arrays = tuple(_readonly(value) for value in arrays)
        # the fields as `__post_init__` stores them (a frozen dataclass: straight into __dict__)
        est.__dict__.update(method=method, t_s=t_s, mean=arrays[0], cov=arrays[1], model=model,
                            drag_k_per_m=drag_k_per_m, cov_full=arrays[2], t_first_s=t_first_s, n_frames=n_frames,
                            info=MappingProxyType(info), flags=flags, spin_radps=arrays[3], anchors=anchors,
                            time_offsets=time_offsets)
        return est

    # ------------------------------------------------------------------ derived values
    @property
    def p_world(self) -> FloatArray:
        return self.mean[:3]

    @property
    def v_world(self) -> FloatArray:
        return self.mean[3:6]

    @property
    def layout(self) -> ParamLayout:
        """Which parameters were estimated (the augmented state's layout)."""
        return ParamLayout(self.drag_k_per_m is not None, self.spin_radps is not None)

    @property
    def effective_model(self) -> BallisticModel:
        """The model with the estimated drag constant (clipped at 0) and spin, if any."""
        model = self.model
        if self.drag_k_per_m is not None:
            model = model.with_drag(max(self.drag_k_per_m, 0.0))
        if self.spin_radps is not None:
            model = model.with_spin(self.spin_radps)
        return model

    def _augmented(self) -> tuple[FloatArray, FloatArray]:
        """[p, v, (k), (omega)] and its covariance (the 6-state when nothing was estimated)."""
        if self.cov_full is None:
            return self.mean, self.cov
        parts = [self.mean] + ([[self.drag_k_per_m]] if self.drag_k_per_m is not None else []) \
            + ([self.spin_radps] if self.spin_radps is not None else [])
        return np.concatenate(parts), self.cov_full

    def full_state_at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """`state_at` with the estimated parameters: [p, v, (k), (omega)] and its full covariance
        at `t_s` (the parameters are constant; their covariance with [p, v] is carried)."""
        return self._propagated(t_s, full=True)

    def state_at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Mean (6,) and covariance (6, 6) of [p, v] at `t_s` [s] (forward or back).

        The covariance is propagated to first order through the model without
        process noise (the model is the ballistic one; add your own for
        unmodelled accelerations). Propagation is bounded: `t_s` more than
        `crossing.MAX_HORIZON_S` from the estimate's time is refused (a ball
        flight lasts seconds; beyond that the model says nothing).

        Raises
        ------
        InvalidInputError
            `t_s` is not a finite real number (a string, a bool, None, an array
            or a complex is refused), or is beyond the horizon.
        """
        return self._propagated(t_s, full=False)

    def _propagated(self, t_s: object, full: bool) -> tuple[FloatArray, FloatArray]:
        if isinstance(t_s, np.ndarray) and t_s.ndim > 0:
            raise InvalidInputError(f"t_s must be one time [s], got an array of shape {t_s.shape}")
        t = as_float(t_s, "t_s")
        if abs(t - self.t_s) > MAX_HORIZON_S:
            raise InvalidInputError(f"t_s = {t:g} s is {abs(t - self.t_s):.3g} s from the estimate at {self.t_s:g} s; "
                                    f"propagation is bounded to {MAX_HORIZON_S:g} s (are the times in seconds?)")
        t_ref, mean, cov = self._reference(t)
        layout = ParamLayout.of_dim(mean.shape[0])
        if layout.drag:
            mean = mean.copy()
            mean[6] = max(mean[6], 0.0)
        x_new, Phi = self.model.propagate_state_jacobian(mean, t - t_ref, layout)
        J = Phi if full else Phi[:6]
        return (x_new if full else x_new[:6]), J @ cov @ J.T

    def _reference(self, t: float) -> tuple[float, FloatArray, FloatArray]:
        """The state to propagate to t from, so that no bounce is run backwards: the estimate
        itself for t after it; else the last state at or before t while t precedes the bounce
        that follows that state, and the next state (after that bounce) otherwise."""
        mean, cov = self._augmented()
        if not self.anchors or t >= self.t_s:
            return self.t_s, mean, cov
        refs = [(a.t_s, np.asarray(a.x), np.asarray(a.cov)) for a in self.anchors] + [(self.t_s, mean, cov)]
        after = next(i for i, r in enumerate(refs) if r[0] >= t)
        if after == 0 or t < self._bounce_after_anchor[after - 1]:
            return refs[after if after == 0 else after - 1]
        return refs[after]

    @cached_property
    def _events_after_anchor(self) -> tuple[list[BounceEvent], ...]:
        """For each anchor, the bounces met carrying it forward to the next state (anchor or estimate)."""
        times = [a.t_s for a in self.anchors] + [self.t_s]
        layout = self.layout
        return tuple(self.model.bounce_events(_clipped(a.x, layout), t_next - a.t_s, layout)
                     for a, t_next in zip(self.anchors, times[1:]))

    @property
    def _bounce_after_anchor(self) -> tuple[float, ...]:
        """For each anchor, the time of the first bounce after it (inf if none before the next state)."""
        return tuple(a.t_s + found[0].t_rel_s if found else np.inf
                     for a, found in zip(self.anchors, self._events_after_anchor))

    @cached_property
    def bounces(self) -> tuple[Bounce, ...]:
        """Every bounce of the flight from the first frame used to `BOUNCE_LOOKAHEAD_S` after
        the estimate's time: those the frames saw (`predicted` False) and the next ones
        predicted (empty without a table, or for a ball that never reaches it).

        A bounce the frames saw is located from the state after it (the next anchor, or the
        estimate itself), carried back to the table: that state has seen the outgoing flight,
        which shows where and when the ball left the table; the state before it (the anchor)
        gives the incoming velocity and spin."""
        if self.model.table is None:
            return ()
        mean, cov = self._augmented()
        layout = ParamLayout.of_dim(mean.shape[0])
        refs = [(a.t_s, np.asarray(a.x), np.asarray(a.cov)) for a in self.anchors] + [(self.t_s, mean, cov)]
        out: list[Bounce] = []
        for (t_a, _, _), (t_b, x_b, P_b), ahead in zip(refs[:-1], refs[1:], self._events_after_anchor):
            back = self.model.bounce_events(_clipped(x_b, layout), t_a - t_b, layout)
            if not back:
                continue
            e = back[0]                                   # integrated backwards: z_before is just after contact
            z_in = ahead[0].z_before if ahead else e.z_after
            out.append(_bounce_of(e, t_b, layout, P_b, z_in=z_in, z_out=e.z_before, predicted=False))
        x, P = _clipped(mean, layout), cov
        for e in self.model.bounce_events(x, BOUNCE_LOOKAHEAD_S, layout):
            if len(out) >= MAX_BOUNCES:
                break
            out.append(_bounce_of(e, self.t_s, layout, P, z_in=e.z_before, z_out=e.z_after, predicted=True))
        return tuple(out)

    def crossing(self, plane: Plane, *, after_t_s: float | None = None) -> Crossing:
        """The first crossing of `plane` after `after_t_s` (default: the first frame used).

        Raises `GeometryError` if the predicted trajectory never crosses it.
        """
        if not isinstance(plane, Plane):
            raise InvalidInputError(f"plane must be an estim.Plane, got {type(plane).__name__}")
        mean, cov = self._augmented()
        after = self.t_first_s if after_t_s is None else as_float(after_t_s, "after_t_s")
        if abs(after - self.t_s) > MAX_HORIZON_S:
            raise InvalidInputError(f"after_t_s = {after:g} s is beyond the {MAX_HORIZON_S:g} s horizon of the "
                                    f"estimate at {self.t_s:g} s (are the times in seconds?)")
        return crossing_of_state(self.model, self.t_s, mean, cov, plane, after_t_s=after)

    def __repr__(self) -> str:
        p, v = self.p_world, self.v_world
        s = np.sqrt(np.diag(self.cov))
        k = "" if self.drag_k_per_m is None else f", k = {self.drag_k_per_m:.4f} 1/m"
        if self.spin_radps is not None:
            w = self.spin_radps / (2 * np.pi)
            k += f", spin = ({w[0]:.1f}, {w[1]:.1f}, {w[2]:.1f}) rev/s"
        flags = f", flags={list(self.flags)}" if self.flags else ""
        return (f"BallisticEstimate({self.method!r} at t = {self.t_s:.3f} s from {self.n_frames} frames: "
                f"p = ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) +- {1e3 * s[:3].max():.2f} mm, "
                f"v = ({v[0]:.3f}, {v[1]:.3f}, {v[2]:.3f}) m/s{k}{flags})")


def _readonly(value: FloatArray | None) -> FloatArray | None:
    """A read-only float64 copy (None stays None)."""
    if value is None:
        return None
    value = np.array(value, dtype=np.float64)
    value.flags.writeable = False
    return value


def _clipped(x: FloatArray, layout: ParamLayout) -> FloatArray:
    """The state with its drag constant clipped at 0 (as `state_at`)."""
    x = np.array(x, dtype=np.float64)
    if layout.drag:
        x[6] = max(x[6], 0.0)
    return x


def _bounce_of(e: BounceEvent, t_ref_s: float, layout: ParamLayout, cov: FloatArray, *, z_in: FloatArray,
               z_out: FloatArray, predicted: bool) -> Bounce:
    """A `Bounce` from an event met propagating from a state at `t_ref_s` of covariance `cov`
    (either way in time): the event's derivatives (with respect to the full state) restricted
    to the layout; `z_in`, `z_out` the full states just before and after the contact."""
    idx = layout.full_index
    dt = e.dt_dz0[idx]
    Jp = e.dz_before_dz0[:3][:, idx]
    return Bounce(t_ref_s + e.t_rel_s, readonly_copy(e.z_before[:3]), readonly_copy(Jp @ cov @ Jp.T),
                  float(dt @ cov @ dt), readonly_copy(z_in[3:6]), readonly_copy(z_out[3:6]),
                  readonly_copy(z_in[7:10]), readonly_copy(z_out[7:10]), predicted)
