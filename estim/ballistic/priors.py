"""Gaussian priors of the physical parameters an estimator may hold in its state.

Defaults are weakly informative for sport balls: drag k ~ N(0.02, 0.05^2) [1/m]
(a tennis ball has k ~ 0.02, a table-tennis ball ~ 0.14, docs/sources.md), spin
omega ~ N(0, (150 rad/s)^2 I) per axis (30 rev/s of topspin is 188 rad/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estim.ballistic.models import ParamLayout
from estim.errors import InvalidInputError
from estim.typing import FloatArray


@dataclass(frozen=True)
class ParamPrior:
    """Prior means and standard deviations of the drag constant and the spin."""

    drag_mean_per_m: float = 0.02
    drag_std_per_m: float = 0.05
    spin_mean_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    spin_std_radps: float = 150.0

    def __post_init__(self) -> None:
        for name in ("drag_mean_per_m", "drag_std_per_m", "spin_std_radps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise InvalidInputError(f"{name} must be a finite number, got {v!r}")
        if self.drag_std_per_m <= 0 or self.spin_std_radps <= 0:
            raise InvalidInputError("prior standard deviations must be > 0")
        w = np.asarray(self.spin_mean_radps, dtype=np.float64)
        if w.shape != (3,) or not np.isfinite(w).all():
            raise InvalidInputError(f"spin_mean_radps must be 3 finite numbers, got {self.spin_mean_radps!r}")
        object.__setattr__(self, "spin_mean_radps", tuple(float(c) for c in w))

    def mean(self, layout: ParamLayout) -> FloatArray:
        """Prior mean of the parameter block of `layout` (k, then omega)."""
        return np.array(([self.drag_mean_per_m] if layout.drag else []) +
                        (list(self.spin_mean_radps) if layout.spin else []), dtype=np.float64)

    def cov(self, layout: ParamLayout) -> FloatArray:
        """Prior covariance of that block (diagonal)."""
        std = ([self.drag_std_per_m] if layout.drag else []) + ([self.spin_std_radps] * 3 if layout.spin else [])
        return np.diag(np.square(std)) if std else np.zeros((0, 0))


DEFAULT_PRIOR = ParamPrior()
