"""The experiments of Valencia 1996 (network of Jacobians) in the workcell: `estim jacnet`.

docs/sources.md (Valencia 1996); the paper's section 5. `run_experiments` measures the
paper's 5 x 17 x 8 grid in `sim.workcell` (analytic mode by default: projected
LED centres plus pixel noise; ``mode="rendered"`` differences rendered LED-on /
LED-off images, much slower), fits the network with finite differences
(the paper) and/or the GTSAM factor graph, and reproduces:

Table I
    The arm is positioned at every box centre of the grid (the centre of each
    cell between 8 neighbouring nodes: 4 x 16 x 7 = 448 points for 5 x 17 x 8;
    the paper reports 513 points "distributed as explained below", which no
    box-centre count of its grid gives). The target of each point is what the
    unbumped cameras see with the end point exactly there (the workcell's
    noise-free projection of the true point, "where the operator clicks"); the
    network never sees the point. Each run is the open-loop move (eq. 13) and
    exactly two modified-Newton corrections (`estim.jacnet.position` with a
    vanishing tolerance, so that it never stops early, and ``max_cycles=2``).
    A wrapper around the plant records, after every move, the TRUE position the
    tool landed at (the workcell's repeatability noise included); the error
    after k cycles [mm] is ``|p_tool_k - p_box_centre|``.
Table II
    The same errors split into the paper's two zones, "a central parallelepiped
    (zone 1) and the rest (zone 2), each one containing half of the test
    points": points are ranked by their normalised Chebyshev distance from the
    centre of the grid (``max_a |p_a - centre_a| / half_extent_a``, ties by the
    normalised Euclidean distance) and the first half is zone 1.
Camera bump
    After measuring, both cameras are turned by `bump_deg` (default 10 deg) in
    yaw (about the world vertical through the camera centre; left +, right -)
    and pitch (about the camera's x axis), in a second workcell with the same
    arm. 25 random points inside the grid (seeded) that both bumped cameras see
    are targeted with what the BUMPED cameras see of them, and the network
    measured with the unbumped cameras positions the arm with
    ``position(net, target, bumped_plant, tol_px=3.0, max_cycles=10)``: the
    reported cycles are that call's ``r.cycles`` (paper: <= 5 on all 25). The
    paper's 3 px is a sum over the coordinates; `position` stops on the
    Euclidean norm, so the summed (L1) error at the stop is reported beside it.
Storage
    `JacobianNetwork.nbytes_per_node` (float32 c, q, J: 60 bytes for
    dv = dm = 3) and the total, against the paper's 80 bytes / 55 KB, plus the
    size of the saved ``.npz`` file.
Scale case
    The paper's industrial cell (8-10x the volume, nodes twice as dense,
    < 3.5 MB): `estim.bench.jacnet.make_case("industrial")`, 20 x 68 x 32 =
    43,520 nodes on the analytic SCARA plant (`estim.jacnet.analytic`: the
    workcell's arm cannot reach twice the workspace, and measuring 300,000
    poses in pybullet is needlessly slow). Fit and query times, storage, and
    positioning errors at random points (noise-free plant).

Seeds and workers
    Node i of the grid, Table I run i and bump run i each draw their noise from
    their own generator, ``default_rng([seed, stream, i])`` (streams 0, 1, 4;
    `sim.workcell.measure.item_rng`; both fits see the same runs' noise), so
    ``executor=`` (``estim jacnet --workers N`` / ``--scheduler``) runs them as
    batches on Dask, each task in a workcell (pybullet client) built on the worker,
    and the report less its wall times (``as_dict(timings=False)``, what ``--json``
    writes) is the same for 1, 2 or N workers and any ``chunk_size``.

Rerun (``rrd=path``): the cameras, the nodes in 3-D and in each image, every
node's Jacobian as image arrows per motor axis and fit, and a few positioning
runs (Table I and bump) cycle by cycle on the ``cycle`` timeline
(`estim.recording`, section "Jacobian network").
"""

from sim.jacnet_experiments.experiments import run_experiments
from sim.jacnet_experiments.points import box_centres, bump_points, bumped_cameras, central_half
from sim.jacnet_experiments.results import (PAPER, TIMING_KEYS, BumpResult, ErrorTable, FitResult, JacnetReport,
                                            ScaleResult)

__all__ = [
    "PAPER",
    "TIMING_KEYS",
    "BumpResult",
    "ErrorTable",
    "FitResult",
    "JacnetReport",
    "ScaleResult",
    "box_centres",
    "bump_points",
    "bumped_cameras",
    "central_half",
    "run_experiments",
]
