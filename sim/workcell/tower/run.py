"""Building towers: `build_tower` (one seeded scene, every block) and `run_towers` (several seeds).

Each block (package docstring): the arm is parked and both cameras imaged; the block is
picked (positioning, wrist alignment, contact, grasp) and placed on the tower (`TowerTask.place`);
the placed block is scored against the truth (`sim.workcell.tower.score`) and the new tower seen.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from estim.errors import GeometryError
from estim.validation import as_int
from sim.workcell.block_vision import BlockBlob, find_blocks
from sim.workcell.blocks import BlockSpec
from sim.workcell.tower.eyes import TaskFailed, nearest_blob, pair_blobs, union_bbox
from sim.workcell.tower.maps import TowerNetwork, measure_network
from sim.workcell.tower.score import TowerReport, TowerRun, block_under, tower_standing, yaw_difference_rad
from sim.workcell.tower.task import TowerTask

__all__ = ["build_tower", "run_towers"]


def build_tower(
    n_blocks: int = 4,
    seed: int = 0,
    *,
    network: TowerNetwork | None = None,
    spec: BlockSpec | None = None,
    hover_px: float = 30.0,
    place_hover_px: float = 40.0,
    centre_tol_px: float = 0.5,
    recorder: Any = None,
    keep_snapshots: bool = False,
) -> TowerRun:
    """Build one tower of `n_blocks` blocks (module docstring); never raises for a failed task (see ``failure``).

    Parameters
    ----------
    n_blocks : int
        Blocks in the scene, all stacked (2..8).
    seed : int
        The scene (positions, yaws) and the noise.
    network : TowerNetwork, optional
        Default: `measure_network` (a grid measurement: pass one to reuse it over runs).
    hover_px, place_hover_px : float
        How far above the block's / tower's top the end point first goes [px, image v].
    centre_tol_px : float
        Centring tolerance of the held block over the tower [px].
    recorder : callable, optional
        ``recorder(task, what, target_c)`` after each step (the Rerun logger).
    keep_snapshots : bool
        Keep both camera images at the first pick, midway and the end.
    """
    n_blocks = as_int(n_blocks, "n_blocks", min=2, max=8)
    seed = as_int(seed, "seed", min=0)
    t0 = time.perf_counter()
    tn = measure_network() if network is None else network
    task = TowerTask(tn, n_blocks, seed, spec, recorder)
    offsets: list[float] = []
    yaws: list[float] = []
    snaps: dict[str, np.ndarray] = {}
    failure, kind, failed_block = "", "", None
    tower_ids: list[int] = []
    stage, block_no = "first images", None
    try:
        task.park()
        images = task.eyes.full()
        pairs = pair_blobs(tn, find_blocks(images[0]), find_blocks(images[1]))
        if len(pairs) < n_blocks:
            raise TaskFailed(f"found {len(pairs)} of {n_blocks} blocks in both images", "blocks_not_found")
        pairs = [(task.eyes.fine(0, p[0]), task.eyes.fine(1, p[1])) for p in pairs]  # the edges, sub-pixel
        centre = np.array([319.5, 239.5])
        blobs = (find_blocks(images[0]), find_blocks(images[1]))
        base = min(pairs, key=lambda p: (_clutter(tn, p, blobs, n_blocks, place_hover_px),
                                         float(np.linalg.norm(p[0].centre_uv_px - centre))))
        tower = base
        tower_ids = [block_under(task, base)]  # scoring only
        # a block's height in each image [rows]: the top block of the tower is the blob's top that many rows
        block_rows = [base[i].bbox_px[3] - base[i].bbox_px[1] + 1 for i in (0, 1)]
        task.block_area_px = [base[0].area_px, base[1].area_px]
        rest = [p for p in pairs if p is not base]
        rest.sort(key=lambda p: float(np.linalg.norm(p[0].centre_uv_px - base[0].centre_uv_px)))
        task.log("scene", None)
        for k, block in enumerate(rest[: n_blocks - 1]):
            if keep_snapshots and k == 0:
                snaps["pick"] = images
            # ---- pick
            stage, block_no = "pick", k + 2
            task.cell.gripper_yaw_rad = math.pi / 2
            q = task.goto_above(block, hover_px)
            task.align_wrist(q, block)
            q = task.descend_until(q, lambda: task.scene.touching() is not None)
            held = task.scene.grasp()
            if held is None:
                raise TaskFailed("the pad touched nothing it could hold", "grasp_missed")
            q[0] += 0.2  # lift (motor counts)
            task.move(q)
            # ---- place
            stage = "place"
            touch = lambda held=held: task.scene.gap_between_m(held, tower_ids[-1]) <= 0.0015
            task.place(tower, block_rows, place_hover_px, centre_tol_px, touch)
            # ---- score (truth)
            poses = task.scene.block_poses()
            ids = task.scene.block_ids
            below, placed = poses[ids.index(tower_ids[-1])], poses[ids.index(held)]
            offsets.append(1e3 * float(np.linalg.norm(placed[:2] - below[:2])))
            yaws.append(abs(math.degrees(yaw_difference_rad(placed[3], below[3], task.scene.spec))))
            tower_ids.append(held)
            if not tower_standing(task, tower_ids):  # scoring: a fallen tower is not built on
                raise TaskFailed("the tower toppled when the block was let go", "tower_toppled")
            # ---- the new tower, seen with the arm parked
            stage = "seeing the tower"
            task.park()
            imgs = [task.eyes.window(i, union_bbox(tower[i].bbox_px), 120) for i in (0, 1)]
            new = [task.eyes.fine(i, nearest_blob(find_blocks(img, offset_uv_px=off, top_rows=block_rows[i]),
                                                  tower[i].centre_uv_px), block_rows[i])
                   for i, (img, off) in enumerate(imgs)]
            tower = (new[0], new[1])
            task.log("placed", None)
            if keep_snapshots and k == (n_blocks - 1) // 2 - 1 + (n_blocks - 1) % 2:
                snaps["midway"] = task.eyes.full()
        if keep_snapshots:
            snaps["end"] = task.eyes.full()
    except (TaskFailed, GeometryError) as exc:
        kind = exc.kind if isinstance(exc, TaskFailed) else "out_of_reach"
        failed_block = block_no
        failure = f"{stage}: {exc}" if block_no is None else f"block {block_no}, {stage}: {exc}"
    finally:
        standing = tower_standing(task, tower_ids)
        task.close()
    if not failure and not standing:
        kind, failure = "tower_toppled", "the tower did not stand"
    completed = not failure and len(offsets) == n_blocks - 1
    return TowerRun(seed, bool(completed), n_blocks, tuple(offsets), tuple(yaws), tuple(task.cycles),
                    time.perf_counter() - t0, failure, snaps, kind, failed_block, stage if failure else "",
                    tuple(h.sigma_rad for h in task.headings))


def _clutter(tn: TowerNetwork, pair: tuple[BlockBlob, BlockBlob], blobs: tuple[tuple[BlockBlob, ...], ...],
             n_blocks: int, hover_px: float) -> int:
    """How many other blobs lie, in either image, where the held blocks will be seen over a tower built on
    `pair`: along the image of the vertical through its centre (`VerticalField`), from its top up by the
    tower's height and a block's and the hover, as wide as the block and 4 px more on each side. A held block's
    blob that meets another's there merges with it (measured: a centring thrown off, a block set down beside
    the tower); the base is chosen where there are none."""
    count = 0
    for i in (0, 1):
        b = pair[i]
        rows = b.bbox_px[3] - b.bbox_px[1] + 1
        half = 0.5 * (b.bbox_px[2] - b.bbox_px[0]) + 4.0
        v_lo, v_hi = b.top_v_px, b.top_v_px - n_blocks * rows - hover_px
        for o in blobs[i]:
            if np.linalg.norm(o.centre_uv_px - b.centre_uv_px) < 3.0:
                continue  # the base itself
            v0, v1 = max(o.bbox_px[1], v_hi), min(o.bbox_px[3], v_lo)
            if v0 > v1:
                continue
            for v in np.linspace(v0, v1, 5):
                u = tn.vertical[i].u_at(b.centre_uv_px, float(v))
                if o.bbox_px[0] - 1 <= u + half and u - half <= o.bbox_px[2] + 1:
                    count += 1
                    break
    return count


def run_towers(n_blocks: int = 4, runs: int = 5, seed: int = 0, *, recorder_factory: Any = None,
               progress: bool = False) -> TowerReport:
    """`runs` towers with seeds ``seed, seed + 1, ...``, one measured network for all (`measure_network`).

    `recorder_factory(run_index)` may give each run a recorder (see `build_tower`).
    """
    runs = as_int(runs, "runs", min=1, max=1000)
    seed = as_int(seed, "seed", min=0)
    t0 = time.perf_counter()
    tn = measure_network(seed)
    out = []
    for k in range(runs):
        rec = recorder_factory(k) if recorder_factory is not None else None
        out.append(build_tower(n_blocks, seed + k, network=tn, recorder=rec))
        if progress:
            print(f"tower {k + 1}/{runs}: {'complete' if out[-1].completed else 'failed: ' + out[-1].failure}",
                  flush=True)
    return TowerReport(tuple(out), tn.measure_s, time.perf_counter() - t0)
