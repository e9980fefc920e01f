"""Population priors learned from training shots' whole flights (empirical Bayes).

From the whole-flight fits (`whole_flight.fit_whole_flights`) of the **training shots
only**, `FlightPriors.learn` estimates

- the population distribution of drag and spin, Gaussian in the shot frame (e_t along the
  first frame's horizontal velocity, e_s = e_z x e_t, e_z), where topspin is one sign for
  every heading: theta_b = (k, omega_t, omega_s, omega_z), mean and covariance;
- the measurement noise per frame index and axis: the RMS residual of the whole-flight fits
  at that frame (the first frames, near the hitting player, are several times noisier),
  inflated for the residuals' lag-1 autocorrelation. The axes are the noise's own: z, and
  the principal axes of the pooled horizontal residuals (a turn `noise_yaw_rad` about z),
  so that a lab's frame may have any yaw; they are the file's own x and y when the principal
  axes lie within `NOISE_AXES_SNAP_DEG` of them (as the table-tennis data's do, 3 deg);
- the table: the plane through the bounce points, which are ball centres at contact
  (`estim.ballistic.motion.table.Table.fit`, unbounded), unless one is given (a level table
  at a known height);
- the bounce map and its residual covariance (`estim.ballistic.motion.bounce.LinearBounce.fit`,
  the linear map of Achterhold et al. 2023, on the bounces rotated into that table's frame);
- the drag after the bounce (mean of the outgoing fits).

`ModelConfig` switches parts off for the ablations. Nothing else goes in, so the priors
of a test fold depend on its training shots alone (tested by removing and perturbing the
test fold's shots).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from estim.ballistic.motion import DEFAULT_G
from estim.ballistic.motion.bounce import LinearBounce, bounce_frame
from estim.ballistic.motion.table import Table
from estim.errors import InsufficientDataError, InvalidInputError
from estim.flights.ball import BALL_RADIUS_M
from estim.flights.whole_flight import WholeFlightFit
from estim.typing import FloatArray
from estim.validation import as_bool, as_float, readonly_copy

MIN_TRAINING_SHOTS = 10  # shots with finite whole-flight fits that priors are learned from
N_NOISE_FRAMES = 40  # frame indices with their own noise level; later frames share the last one
FLAT_SPIN_SIGMA_RADPS = 1.0e4  # "no priors": spin effectively free
FLAT_K_SIGMA = 10.0  # "no priors": drag effectively free [1/m]
NOISE_AXES_SNAP_DEG = 10.0  # principal noise axes this close to the file's x, y: the file's axes are kept


def shot_frame(v_world: FloatArray) -> FloatArray:
    """Rotations (..., 3, 3) whose columns are the shot frame (e_t, e_s, e_z) in world for
    velocities (..., 3) in world: `bounce_frame` with world up for the normal. A world vector
    x maps to the shot frame by R^T x."""
    return bounce_frame(v_world)


@dataclass(frozen=True)
class ModelConfig:
    """What the predictor models (the ablations switch one part off each).

    priors : population priors on drag and spin and per-frame noise (False: the window's
        frames alone decide drag and spin, maximum likelihood, one noise level)
    spin : Magnus force in flight and spin in the bounce map (False: drag only)
    table_fit : contact plane fitted to training bounces (False: a level table, at z = 0 unless
        `FlightPriors.learn` is told another height)
    calibrate : the window-fit correction and covariance scale of `estim.flights.calibration`
        (False: the MAP estimate and its Laplace covariance as they are)
    g : gravity [m/s^2] of every fit and rollout (default `estim.ballistic.motion.DEFAULT_G`);
        the whole-flight fits of `benchmark.prepare` must use the same value
    """

    priors: bool = True
    spin: bool = True
    table_fit: bool = True
    calibrate: bool = True
    g: float = DEFAULT_G

    def __post_init__(self) -> None:
        for name in ("priors", "spin", "table_fit", "calibrate"):
            object.__setattr__(self, name, as_bool(getattr(self, name), name))
        object.__setattr__(self, "g", as_float(self.g, "g", min=0.0))

    @property
    def name(self) -> str:
        parts = [p for p, on in (("no priors", self.priors), ("drag only", self.spin),
                                 ("no table fit", self.table_fit), ("no calibration", self.calibrate)) if not on]
        if self.g != DEFAULT_G:
            parts.append(f"g = {self.g:g} m/s^2")
        return ", ".join(parts) if parts else "full"


ABLATIONS = {
    "full": ModelConfig(),
    "no priors": ModelConfig(priors=False),
    "drag only": ModelConfig(spin=False),
    "no table fit": ModelConfig(table_fit=False),
    "no calibration": ModelConfig(calibrate=False),
}


def _finite_fit(fit: WholeFlightFit) -> bool:
    """Every number of a whole-flight fit finite (a failed fit holds NaN)."""
    values = (fit.t_in_s, fit.x_in, fit.t_out_s, fit.x_out, fit.t_bounce_s, fit.p_bounce, fit.v_in, fit.v_out,
              fit.omega_in, fit.omega_out, fit.residual_in_m, fit.residual_out_m)
    try:
        return all(bool(np.isfinite(np.asarray(v, dtype=np.float64)).all()) for v in values) \
            and np.asarray(fit.residual_in_m).ndim == 2 and np.asarray(fit.residual_in_m).shape[0] > 0
    except (TypeError, ValueError):
        return False


def _yaw(angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def noise_yaw(residuals: Sequence[FloatArray]) -> float:
    """The turn [rad] about z, in (-pi/4, pi/4], of the principal axes of the pooled horizontal
    residuals (n_i, 3) from the file's x, y; 0 when within `NOISE_AXES_SNAP_DEG` of them. (A
    diagonal noise model is the same for axes a quarter turn apart.)"""
    r = np.concatenate([np.asarray(x, dtype=np.float64)[:, :2] for x in residuals])
    c = r.T @ r
    _, v = np.linalg.eigh(c)
    major = math.atan2(v[1, 1], v[0, 1])
    phi = (major + math.pi / 4) % (math.pi / 2) - math.pi / 4
    return 0.0 if abs(math.degrees(phi)) <= NOISE_AXES_SNAP_DEG else phi


def _lag1_autocorrelation(residuals: Sequence[FloatArray]) -> float:
    """Pooled lag-1 autocorrelation of per-shot residual series (n_i, 3), clipped to [0, 0.9]."""
    num = den = 0.0
    for r in residuals:
        d = r - r.mean(axis=0)
        num += float(np.sum(d[1:] * d[:-1]))
        den += float(np.sum(d * d))
    return float(np.clip(num / den, 0.0, 0.9)) if den > 0 else 0.0


@dataclass(frozen=True, eq=False)
class FlightPriors:
    """Everything a test shot's prediction learns from other shots.

    Attributes
    ----------
    theta_mean : (4,) prior mean of (k [1/m], omega_t, omega_s, omega_z [rad/s]) in the shot frame
    theta_cov : (4, 4) its covariance
    sigma_m : (N_NOISE_FRAMES, 3) measurement noise std [m] by frame index and axis of the noise frame
    table : Table (unbounded; its ``bounce`` is `bounce`);  bounce : LinearBounce in the table frame
    k_out_per_m : drag after the bounce [1/m]
    config : ModelConfig;  shot_ids : the training shots they were learned from
    theta_offset_b : (4,) correction added to a window fit's theta, in its shot frame
        (`estim.flights.calibration`; zero until calibrated)
    cov_scale : factor on the window fit's covariance before propagation (1 until calibrated)
    noise_lag1 : lag-1 autocorrelation of the residuals (pooled over shots and axes); `sigma_m`
        includes its inflation sqrt((1 + rho) / (1 - rho))
    noise_yaw_rad : the noise frame: the file's axes turned by this [rad] about z (`noise_axes`)
    """

    theta_mean: FloatArray
    theta_cov: FloatArray
    sigma_m: FloatArray
    table: Table
    bounce: LinearBounce
    k_out_per_m: float
    config: ModelConfig
    shot_ids: tuple[str, ...]
    theta_offset_b: FloatArray = field(default_factory=lambda: np.zeros(4))
    cov_scale: float = 1.0
    noise_lag1: float = 0.0
    noise_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("theta_mean", "theta_cov", "sigma_m", "theta_offset_b"):
            object.__setattr__(self, name, readonly_copy(getattr(self, name)))

    def sigma_for(self, n_frames: int) -> FloatArray:
        """(n_frames, 3) noise std [m] of frames 0 .. n_frames - 1, along the noise axes (`noise_axes`)."""
        idx = np.minimum(np.arange(n_frames), self.sigma_m.shape[0] - 1)
        return self.sigma_m[idx]

    def noise_axes(self) -> FloatArray | None:
        """(3, 3) columns: the noise frame's axes in world (a world vector x is R^T x there); None for the
        file's own axes."""
        return None if self.noise_yaw_rad == 0.0 else _yaw(self.noise_yaw_rad)

    def noise_cov(self, n_frames: int) -> FloatArray:
        """(n_frames, 3, 3) noise covariances [m^2] of frames 0 .. n_frames - 1 in world."""
        sigma = self.sigma_for(n_frames)
        cov = np.zeros((n_frames, 3, 3))
        cov[:, [0, 1, 2], [0, 1, 2]] = sigma ** 2
        rot = self.noise_axes()
        return cov if rot is None else rot @ cov @ rot.T

    def theta_prior_world(self, v0: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Prior mean (4,) and covariance (4, 4) of (k, omega) in world for a shot whose first
        velocity is `v0` (3,) (theta_world = blockdiag(1, R) theta_b)."""
        rot = np.eye(4)
        rot[1:, 1:] = shot_frame(np.asarray(v0, dtype=np.float64)[None])[0]
        return rot @ self.theta_mean, rot @ self.theta_cov @ rot.T

    def corrected(self, x: FloatArray) -> FloatArray:
        """Window-fit states (..., 10) with `theta_offset_b` added (rotated by each one's heading)."""
        x = np.array(x, dtype=np.float64)
        rot = shot_frame(x[..., 3:6])
        x[..., 6] += self.theta_offset_b[0]
        x[..., 7:] += np.einsum("...ij,j->...i", rot, self.theta_offset_b[1:])
        return x

    @classmethod
    def learn(cls, fits: Sequence[WholeFlightFit], shot_ids: Sequence[str],
              config: ModelConfig = ModelConfig(), *, table: Table | None = None,
              level_z_m: float = 0.0) -> FlightPriors:
        """Empirical-Bayes priors from training shots' whole-flight fits (>= 10 shots).

        `table`: the table the flights bounce on, when known (its bounce model is replaced by
        the learned one); None: fitted to the training bounces (`config.table_fit`), or level
        with its playing surface at `level_z_m` [m] without the fit.

        A fit holding NaN or inf (a shot the whole-flight fit could not fit) is left out;
        fewer than 10 usable fits raise `InsufficientDataError`."""
        if len(fits) != len(shot_ids):
            raise InvalidInputError(f"fits ({len(fits)}) and shot_ids ({len(shot_ids)}) differ in length")
        if len(fits) < MIN_TRAINING_SHOTS:
            raise InsufficientDataError(f"priors need >= {MIN_TRAINING_SHOTS} training shots, got {len(fits)}")
        for i, f in enumerate(fits):
            if not isinstance(f, WholeFlightFit):
                raise InvalidInputError(f"fits[{i}] must be a WholeFlightFit, got {type(f).__name__}")
        # a fit that failed (NaN or inf anywhere) says nothing about the population: leave it out
        usable = [i for i, f in enumerate(fits) if _finite_fit(f)]
        if len(usable) < MIN_TRAINING_SHOTS:
            bad = [str(shot_ids[i]) for i in range(len(fits)) if i not in set(usable)]
            shown = ", ".join(bad[:5]) + (", ..." if len(bad) > 5 else "")
            raise InsufficientDataError(
                f"priors need >= {MIN_TRAINING_SHOTS} training shots with finite whole-flight fits, got "
                f"{len(usable)} of {len(fits)} ({len(bad)} hold NaN or inf: {shown})")
        fits = [fits[i] for i in usable]
        shot_ids = [shot_ids[i] for i in usable]
        x_in = np.array([f.x_in for f in fits])
        to_b = np.swapaxes(shot_frame(x_in[:, 3:6]), -1, -2)
        theta_b = np.c_[x_in[:, 6], np.einsum("bij,bj->bi", to_b, x_in[:, 7:])]
        mean, cov = theta_b.mean(0), np.cov(theta_b.T)
        omega_in = np.array([f.omega_in for f in fits])
        omega_out = np.array([f.omega_out for f in fits])
        if not config.spin:
            mean[1:] = 0.0
            cov[1:, :] = 0.0
            cov[:, 1:] = 0.0
            cov[1:, 1:] = np.eye(3) * 1e-6  # spin pinned at zero
            omega_in = np.zeros_like(omega_in)
            omega_out = np.zeros_like(omega_out)
        if not config.priors:
            mean = mean.copy()
            cov = np.diag([FLAT_K_SIGMA ** 2] + ([FLAT_SPIN_SIGMA_RADPS ** 2] * 3 if config.spin else [1e-6] * 3))
        # noise per frame index: RMS residual of the whole flights at that index, along the noise axes
        res = [f.residual_in_m for f in fits]
        yaw = noise_yaw(res)
        if yaw != 0.0:
            res = [r @ _yaw(yaw) for r in res]  # rows: world -> noise frame
        sigma = np.empty((N_NOISE_FRAMES, 3))
        for i in range(N_NOISE_FRAMES):
            rows = np.array([r[i] for r in res if r.shape[0] > i])
            sigma[i] = np.sqrt(np.mean(rows ** 2, axis=0)) if rows.shape[0] >= 5 else sigma[i - 1]
        # the residuals of neighbouring frames are correlated (lag-1 rho ~ 0.25 on this data): an
        # AR(1) error carries (1 - rho) / (1 + rho) of the information of white noise of the same
        # variance (the long-run variance of the mean), so the white-noise fit uses sigma inflated by
        # sqrt((1 + rho) / (1 - rho))
        rho = _lag1_autocorrelation(res)
        sigma *= np.sqrt((1.0 + rho) / (1.0 - rho))
        if not config.priors:
            all_res = np.concatenate(res)
            sigma[:] = np.sqrt(np.mean(all_res ** 2, axis=0))
            rho = 0.0
        p_bounce = np.array([f.p_bounce for f in fits])
        if table is not None:
            if not isinstance(table, Table):
                raise InvalidInputError(f"table must be an estim Table or None, got {type(table).__name__}")
        elif config.table_fit:
            table = Table.fit(p_bounce, size_m=None, ball_centres=True, ball_radius_m=BALL_RADIUS_M)
        else:
            table = Table.level(as_float(level_z_m, "level_z_m [m]"), size_m=(math.inf, math.inf),
                                ball_radius_m=BALL_RADIUS_M)
        # the bounce map acts in the table frame: world rows x map to it as x @ axes
        ax = table.axes
        bounce = LinearBounce.fit(np.array([f.v_in for f in fits]) @ ax, omega_in @ ax,
                                  np.array([f.v_out for f in fits]) @ ax, omega_out @ ax, ridge=1e-2,
                                  radius_m=BALL_RADIUS_M)
        table = table.with_bounce(bounce)
        k_out = float(np.mean([f.x_out[6] for f in fits]))
        return cls(mean, cov, sigma, table, bounce, k_out, config, tuple(shot_ids), noise_lag1=float(rho),
                   noise_yaw_rad=float(yaw))
