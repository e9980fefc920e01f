"""The parts a `Tracker` is assembled from, each a small public protocol a user can replace.

    tracker = Tracker(sensor, motion, backend, initiator=..., gater=..., restarts=...)

- `Motion`: the flight physics of the track (a `BallisticModel` with the known
  parameters), which parameters are estimated (`ParamLayout`) and their priors.
- `Backend`: the estimator proper. ``begin`` starts it from a consensus; then, per
  frame, ``predict`` gives the predicted position for the gate, ``update`` uses the
  rows the gate passed, ``coast`` carries it through a frame without a measurement,
  and ``state`` reads the state. Shipped: `backends.filter_backend.FilterBackend`
  (filterpy kf / ekf / ukf) and `backends.online_smoother.SmootherBackend`
  (GTSAM isam2 / fixed_lag).
- `Initiator`: finds the start of a track from its first 3-D points
  (`init.RobustInitialiser`, a minimal-set consensus).
- `Gater`: tests each frame against the prediction (`gating.Gate`, chi-square).
- `Restarts`: when to start again (`RestartPolicy`: after refused frames in a row,
  and after a gap in the measurements).

The tracker only sequences the parts (`tracker` module); no part knows another's
internals, so a user's own part works in the place of a shipped one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from estim.ballistic.gating import GateResult
from estim.ballistic.init import InitResult
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.priors import ParamPrior
from estim.ballistic.sensors.base import Frame, TriangulatedPoint
from estim.errors import InvalidInputError
from estim.typing import BoolArray, FloatArray
from estim.validation import as_float, as_int


@dataclass(frozen=True)
class Motion:
    """The flight physics a tracker estimates with.

    Attributes
    ----------
    model : BallisticModel
        Gravity and the KNOWN drag constant and spin.
    layout : ParamLayout
        The parameters ESTIMATED in the state after [p, v] (drag k, spin omega).
    prior : ParamPrior or None
        Priors of the estimated parameters (None: `priors.DEFAULT_PRIOR`).
    """

    model: BallisticModel = field(default_factory=BallisticModel)
    layout: ParamLayout = field(default_factory=ParamLayout)
    prior: ParamPrior | None = None

    def method_name(self, backend: str) -> str:
        """The estimator name of `backend` with this motion: ``<backend>[_drag][_spin][_bounce]``."""
        return backend + self.layout.suffix + ("_bounce" if self.model.table is not None else "")

    def __post_init__(self) -> None:
        if not isinstance(self.model, BallisticModel):
            raise InvalidInputError(f"Motion.model must be an estim.ballistic.BallisticModel, "
                                    f"got {type(self.model).__name__}")
        if not isinstance(self.layout, ParamLayout):
            raise InvalidInputError(f"Motion.layout must be an estim.ballistic.ParamLayout, "
                                    f"got {type(self.layout).__name__}")
        if self.prior is not None and not isinstance(self.prior, ParamPrior):
            raise InvalidInputError(f"Motion.prior must be an estim.ballistic.ParamPrior, "
                                    f"got {type(self.prior).__name__}")


State = tuple[FloatArray, FloatArray, float, dict[str, Any]]
"""(x (layout.dim,), P (layout.dim, layout.dim), t_s, extra info) of a backend."""


@runtime_checkable
class Backend(Protocol):
    """An estimator driven frame by frame by a `Tracker`.

    Attributes
    ----------
    name : str
        The backend's name ("ukf", "isam2", ...); the tracker's name adds the
        estimated parameters' suffix.
    point_updates : bool
        True when the backend updates with the frame's triangulated 3-D point
        (the linear "kf"): the tracker then gates that point (`Gater.check_point`)
        and hands it to `update`.
    """

    name: str
    point_updates: bool

    def reset(self) -> None:
        """Forget the track (a restart follows)."""

    def begin(self, start: InitResult, frames: list[Frame]) -> None:
        """Start from the consensus `start`, with the inlier `frames` it came from."""

    def predict(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """The predicted position p (3,) [m] at t_s and its covariance (3, 3) [m^2]."""

    def update(self, frame: Frame, rows: BoolArray, gate_nis: float,
               point: TriangulatedPoint | None) -> float | None:
        """Use the gate-passed `rows` of the frame just predicted (and its gated `point`
        for a point backend); return the update's NIS, or None if nothing was used."""

    def coast(self, t_s: float) -> bool:
        """A frame without any measurement: True when the state moved to t_s (a filter
        predicts through it), False when it stays at the last measured frame."""

    def end_frame(self) -> None:
        """Called after each measured frame is gated (and used, if it passed)."""

    def state(self) -> State:
        """The current state (`State`)."""


@runtime_checkable
class Initiator(Protocol):
    """Finds a track's start from the 3-D points of its first frames."""

    n_refused: int   # points refused on their own so far

    def add(self, t_s: float, point: TriangulatedPoint | None) -> bool:
        """Offer one frame's point; False when it is not kept."""

    def try_initialise(self) -> InitResult | None:
        """The start, or None while the points so far do not give one."""

    def reset(self) -> None:
        """Drop the points offered so far."""

    def fresh(self) -> Initiator:
        """A new, empty initiator with the same settings (for a restart's trial)."""


@runtime_checkable
class Gater(Protocol):
    """Tests a frame against the predicted position before the backend sees it."""

    def check(self, frame: Frame, rows: BoolArray, p_pred: FloatArray, P_pp: FloatArray) -> GateResult:
        """The rows of `frame` that pass, with their NIS."""

    def check_point(self, point: TriangulatedPoint, rows: BoolArray, p_pred: FloatArray,
                    P_pp: FloatArray) -> GateResult | None:
        """The same test on the frame's 3-D point; None when it cannot decide alone."""


@runtime_checkable
class Restarts(Protocol):
    """When a tracker starts again."""

    def after_gap(self, gap_s: float) -> bool:
        """True when a gap of `gap_s` [s] between measured frames begins a new throw."""

    def after_refused(self, n_in_a_row: int) -> bool:
        """True when `n_in_a_row` refused frames mean the estimate, not the frames, is wrong."""


@dataclass(frozen=True)
class RestartPolicy:
    """The shipped `Restarts`: after `max_refused_in_a_row` refused frames, and after a gap
    longer than `max_gap_s` [s]; ``enabled=False`` never restarts (one unbroken run, as an
    RTS smoother over a whole track needs)."""

    max_refused_in_a_row: int = 3
    max_gap_s: float = 0.5
    enabled: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "max_refused_in_a_row", as_int(self.max_refused_in_a_row,
                                                                 "max_refused_in_a_row", min=1))
        gap = as_float(self.max_gap_s, "max_gap_s", finite=False)
        if not gap > 0.0:
            raise InvalidInputError(f"max_gap_s must be > 0 [s] (inf: never), got {self.max_gap_s!r}")
        object.__setattr__(self, "max_gap_s", gap)
        if not isinstance(self.enabled, bool):
            raise InvalidInputError(f"enabled must be True or False, got {self.enabled!r}")

    def after_gap(self, gap_s: float) -> bool:
        return self.enabled and gap_s > self.max_gap_s

    def after_refused(self, n_in_a_row: int) -> bool:
        return self.enabled and n_in_a_row >= self.max_refused_in_a_row


NO_RESTARTS = RestartPolicy(enabled=False, max_gap_s=math.inf)
