"""GTSAM factors of a camera whose clock offset is estimated (`estim.ballistic.clock`).

Variables: D(c), camera c's offset [s] (a Double), beside the graphs' states. A detection of
camera c in frame k (whose time is the camera's stamp plus the start offset ``base_c``) saw the
ball at the frame's time plus ``s = D(c) - base_c``. Its factor carries the frame's augmented
state x_k = [p, v, (k), (omega)] by s through the motion model (the same RK4 map, bounce and
saltation Jacobian of `BallisticModel.propagate_state_jacobian`) and projects it:

    e = h_c(p(t_k + s)) - z_c,   de/dx_k = H_c Phi[:3],   de/dD(c) = H_c v(t_k + s)   [px]

with h_c and H_c camera c's rows of the `PixelModel` (distortion included). Each is one Python
``CustomFactor`` (the price of a measurement GTSAM does not know); the reference camera keeps
its native projection factors. The prior on each offset is a ``PriorFactorDouble`` at 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import D, K, P, V, W, X

from estim.ballistic.backends.factor_graph import read_parameters
from estim.ballistic.backends.gtsam_sensors import robust_noise
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.sensors.base import Frame
from estim.ballistic.sensors.pixels import PixelModel
from estim.errors import InvalidInputError
from estim.typing import BoolArray, FloatArray

D_CHR = gtsam.Symbol(D(0)).chr()


def offset_key(camera: int) -> int:
    """The key of camera `camera`'s clock offset."""
    return D(camera)


def is_offset_key(key: int) -> bool:
    return gtsam.Symbol(key).chr() == D_CHR


@dataclass(frozen=True)
class ClockSetup:
    """The offsets a graph estimates: cameras 1..n-1, their start `base_s` (n,) (the shift
    already applied to the frame times) and the prior standard deviation [s]."""

    base_s: FloatArray
    prior_sd_s: float

    @property
    def cameras(self) -> tuple[int, ...]:
        return tuple(range(1, len(self.base_s)))

    @property
    def keys(self) -> list[int]:
        return [offset_key(c) for c in self.cameras]

    def native_rows(self, rows: BoolArray) -> BoolArray:
        """`rows` without the cameras whose offset is estimated (those get `ClockFactors`)."""
        out = np.array(rows, dtype=bool)
        out[2:] = False
        return out


class ClockFactors:
    """The factors of the module docstring for one sensor, motion model and `ClockSetup`.

    Parameters
    ----------
    sensor : PixelModel
    model, layout : the motion model and the estimated parameters
    per_frame : bool
        The spin is held per frame, W(k) (`factor_graph.spin_per_frame`).
    robust : {None, "huber", "cauchy"}
    setup : ClockSetup
    """

    def __init__(self, sensor: PixelModel, model: BallisticModel, layout: ParamLayout, per_frame: bool,
                 robust: str | None, setup: ClockSetup) -> None:
        if not isinstance(sensor, PixelModel):
            raise InvalidInputError("clock offsets are for the pixels of a rig's cameras (a PixelModel)")
        self.sensor, self.model, self.layout, self.per_frame, self.setup = sensor, model, layout, per_frame, setup
        self._noise = robust_noise(gtsam.noiseModel.Isotropic.Sigma(2, sensor.sigma_px), robust)

    def priors(self) -> list:
        noise = gtsam.noiseModel.Isotropic.Sigma(1, self.setup.prior_sd_s)
        return [gtsam.PriorFactorDouble(key, 0.0, noise) for key in self.setup.keys]

    def insert(self, values: gtsam.Values) -> None:
        for c, key in zip(self.setup.cameras, self.setup.keys):
            values.insert(key, float(self.setup.base_s[c]))

    def _parameter_keys(self, k: int) -> list[int]:
        layout = self.layout
        return ([K(0)] if layout.drag else []) + ([W(k) if self.per_frame else W(0)] if layout.spin else [])

    def batch(self, k: int, frame: Frame, rows: BoolArray) -> list:
        """Factors on (P(k), V(k), [K(0)], [W], D(c)) of the frame's cameras with an offset."""
        return [gtsam.CustomFactor(self._noise, [P(k), V(k)] + self._parameter_keys(k) + [offset_key(c)],
                                   self._error(c, np.asarray(frame.z[c], dtype=np.float64), batch=True))
                for c in self.setup.cameras if rows[2 * c] and rows[2 * c + 1]]

    def online(self, k: int, frame: Frame, rows: BoolArray) -> list:
        """Factors on (X(k), [K(0)], [W], D(c)) of the online graphs."""
        return [gtsam.CustomFactor(self._noise, [X(k)] + self._parameter_keys(k) + [offset_key(c)],
                                   self._error(c, np.asarray(frame.z[c], dtype=np.float64), batch=False))
                for c in self.setup.cameras if rows[2 * c] and rows[2 * c + 1]]

    def shift_s(self, c: int, offset_s: float) -> float:
        """The time from a frame to camera c's exposure for the offset `offset_s` [s]."""
        return float(offset_s) - float(self.setup.base_s[c])

    def _error(self, c: int, z: FloatArray, batch: bool) -> Callable:
        model, layout, sensor = self.model, self.layout, self.sensor
        rows = slice(2 * c, 2 * c + 2)
        base = float(self.setup.base_s[c])
        first = 2 if batch else 1

        def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> FloatArray:
            keys = this.keys()
            x = np.empty(layout.dim)
            if batch:
                x[:3] = values.atPoint3(keys[0])
                x[3:6] = values.atVector(keys[1])
            else:
                x[:6] = values.atVector(keys[0])
            read_parameters(x, values, keys, first, layout)
            s = values.atDouble(keys[-1]) - base
            if jacobians is None:
                x1 = model.propagate_state(x, s, layout)
                return sensor.h(x1[:3])[rows] - z
            x1, Phi = model.propagate_state_jacobian(x, s, layout)
            h, H = sensor.h_and_jacobian(x1[:3])
            Hc = H[rows]
            Jx = Hc @ Phi[:3]
            if batch:
                jacobians[0] = Jx[:, 0:3]
                jacobians[1] = Jx[:, 3:6]
            else:
                jacobians[0] = Jx[:, 0:6]
            j = first
            if layout.drag:
                jacobians[j] = Jx[:, layout.k_index:layout.k_index + 1]
                j += 1
            if layout.spin:
                jacobians[j] = Jx[:, layout.spin_slice]
            jacobians[-1] = (Hc @ x1[3:6]).reshape(2, 1)
            return h[rows] - z

        return error

