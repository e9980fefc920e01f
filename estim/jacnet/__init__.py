"""Network of Jacobians (Domingo & Pelechano, Valencia 1996): uncalibrated visual positioning.

A grid of measured nodes stores visual coordinates c_i [px], motor coordinates q_i
[motor units] and the visuo-motor Jacobian J_i = dq/dc. A visual target is reached
open-loop from the nearest node (eq. 13, sign corrected: q = q0 + J0 (c - c0)) and
then refined by modified-Newton visual feedback with the fixed J0.

Modules: `samples` (GridSamples), `fit` (finite differences | GTSAM factor graph),
`network` (JacobianNetwork, its inverse, files), `lookup` (the single-point nearest-node
grid), `position` (feedback positioning), `learning` (LearningNetwork: Broyden updates,
node insertion, bump detection), `analytic` (a smooth SCARA + stereo plant for tests).
Its timing benchmark is `estim.bench.jacnet`.

Example::

    from estim.jacnet import GridSamples, JacobianNetwork, position
    net = JacobianNetwork.fit(samples, method="factor_graph")
    q = net.motor_for(c_px)
    r = position(net, target_c_px, plant, tol_px=1.0, max_cycles=10)
"""

from estim.jacnet.fit import FitReport
from estim.jacnet.learning import LearningEvents, LearningNetwork, LearningOptions
from estim.jacnet.network import JacobianNetwork, MotorVisualNetwork
from estim.jacnet.position import PositioningResult, position
from estim.jacnet.samples import GridSamples, load_samples, save_samples

__all__ = [
    "FitReport",
    "GridSamples",
    "load_samples",
    "save_samples",
    "JacobianNetwork",
    "LearningEvents",
    "LearningNetwork",
    "LearningOptions",
    "MotorVisualNetwork",
    "PositioningResult",
    "position",
]
