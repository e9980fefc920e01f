"""Gaussian priors of the physical parameters an estimator may hold in its state.

Defaults are weakly informative for sport balls: drag k ~ N(0.02, 0.05^2) [1/m]
(a tennis ball has k ~ 0.02, a table-tennis ball ~ 0.14, docs/sources.md), spin
omega ~ N(0, (150 rad/s)^2 I) per axis (30 rev/s of topspin is 188 rad/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estim.ballistic.models import ParamLayout
from estim.errors import InvalidInputError
from estim.typing import FloatArray
from estim.validation import as_float


@dataclass(frozen=True)
class ParamPrior:
    """Prior means and standard deviations of the drag constant and the spin.

    With `joint_cov` (a 4x4 covariance of (k, omega_x, omega_y, omega_z), e.g. learned from
    other flights, `ParamPrior.gaussian`) the prior is that full Gaussian: correlated and with
    a standard deviation per spin axis; the scalar standard deviations are then its diagonal's
    (the drag's, and the largest spin axis's), for display.
    """

    drag_mean_per_m: float = 0.02
    drag_std_per_m: float = 0.05
    spin_mean_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    spin_std_radps: float = 150.0
    joint_cov: tuple[tuple[float, ...], ...] | None = None

    @classmethod
    def gaussian(cls, mean: object, cov: object) -> ParamPrior:
        """The prior N(mean, cov) of (k [1/m], omega [rad/s]): mean (4,), cov (4, 4) symmetric positive definite."""
        m = np.asarray(mean, dtype=np.float64)
        C = np.asarray(cov, dtype=np.float64)
        if m.shape != (4,) or C.shape != (4, 4) or not (np.isfinite(m).all() and np.isfinite(C).all()):
            raise InvalidInputError(f"a joint prior needs a finite mean (4,) and covariance (4, 4) of (k, omega), "
                                    f"got shapes {m.shape} and {C.shape}")
        sd = np.sqrt(np.abs(np.diag(C)))
        return cls(float(m[0]), float(sd[0]), tuple(float(c) for c in m[1:]), float(sd[1:].max()),
                   tuple(tuple(float(c) for c in row) for row in C))

    def __post_init__(self) -> None:
        for name in ("drag_mean_per_m", "drag_std_per_m", "spin_std_radps"):
            object.__setattr__(self, name, as_float(getattr(self, name), name))
        if self.drag_std_per_m <= 0 or self.spin_std_radps <= 0:
            raise InvalidInputError("prior standard deviations must be > 0")
        w = np.asarray(self.spin_mean_radps, dtype=np.float64)
        if w.shape != (3,) or not np.isfinite(w).all():
            raise InvalidInputError(f"spin_mean_radps must be 3 finite numbers, got {self.spin_mean_radps!r}")
        object.__setattr__(self, "spin_mean_radps", tuple(float(c) for c in w))
        if self.joint_cov is not None:
            try:
                C = np.asarray(self.joint_cov, dtype=np.float64)
            except (TypeError, ValueError):
                raise InvalidInputError(f"joint_cov must be a 4x4 matrix of numbers, got {self.joint_cov!r}") from None
            if C.shape != (4, 4) or not np.isfinite(C).all() or not np.allclose(C, C.T, rtol=1e-9, atol=0.0) \
                    or np.linalg.eigvalsh(0.5 * (C + C.T))[0] <= 0:
                raise InvalidInputError("joint_cov must be a finite, symmetric positive definite 4x4 covariance "
                                        "of (k, omega)")
            object.__setattr__(self, "joint_cov", tuple(tuple(float(c) for c in row) for row in 0.5 * (C + C.T)))

    def mean(self, layout: ParamLayout) -> FloatArray:
        """Prior mean of the parameter block of `layout` (k, then omega)."""
        return np.array(([self.drag_mean_per_m] if layout.drag else []) +
                        (list(self.spin_mean_radps) if layout.spin else []), dtype=np.float64)

    def cov(self, layout: ParamLayout) -> FloatArray:
        """Prior covariance of that block (diagonal, or the block of `joint_cov`)."""
        if self.joint_cov is not None:
            rows = ([0] if layout.drag else []) + ([1, 2, 3] if layout.spin else [])
            return np.array(self.joint_cov)[np.ix_(rows, rows)]
        std = ([self.drag_std_per_m] if layout.drag else []) + ([self.spin_std_radps] * 3 if layout.spin else [])
        return np.diag(np.square(std)) if std else np.zeros((0, 0))


DEFAULT_PRIOR = ParamPrior()
