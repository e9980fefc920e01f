"""Scoring a tower against the simulator's truth: per-run and per-report results.

The task never sees these numbers: the truth only scores it. Per placed block, the horizontal
offset of its centre from the block below [mm] and the yaw difference modulo the top's symmetry
(`BlockSpec.yaw_symmetry_rad`: 90 deg, square tops) [deg]; a tower is complete when every block
stands on the one below (within half a block height of its place), and within the limits when, besides,
every placed block lies within `OFFSET_LIMIT_MM` and `YAW_LIMIT_DEG` of its place. A run that stopped says
why (`TowerRun.failure_kind`, one of `sim.workcell.tower.eyes.FAILURE_KINDS`), at which block and stage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.workcell.block_vision import BlockBlob
from sim.workcell.blocks import BlockSpec

if TYPE_CHECKING:
    from sim.workcell.tower.task import TowerTask

__all__ = ["OFFSET_LIMIT_MM", "YAW_LIMIT_DEG", "TowerReport", "TowerRun", "block_under", "tower_standing",
           "yaw_difference_rad"]

#: The accuracy a placed block must reach: horizontal offset from the block below [mm], yaw difference [deg].
OFFSET_LIMIT_MM = 5.0
YAW_LIMIT_DEG = 5.0


def yaw_difference_rad(a_rad: float, b_rad: float, spec: BlockSpec) -> float:
    """Yaw `a` - `b` of two blocks modulo the top's symmetry (`BlockSpec.yaw_symmetry_rad`), in [-half, half)."""
    p = spec.yaw_symmetry_rad
    return float((a_rad - b_rad + p / 2) % p - p / 2)


@dataclass(frozen=True, eq=False)
class TowerRun:
    """One tower (truth only in the scores).

    Attributes
    ----------
    seed : int
    completed : bool
    blocks : int
        Blocks in the scene (the tower's target height).
    offset_mm, yaw_deg : tuple of float
        Per placed block: horizontal offset from the block below [mm], yaw difference modulo 90 deg [deg].
    cycles : tuple of int
        Feedback corrections of every positioning made.
    wall_s : float
    failure : str
        "" or why the run stopped, in words ("block 3, place: ...").
    snapshots : dict
        Camera images (left, right) at "pick", "midway" and "end" (uint8 (2, H, W, 3)), for figures.
    failure_kind : str
        "" or one of `sim.workcell.tower.eyes.FAILURE_KINDS` ("grasp_missed", "tower_toppled", ...).
    failure_block : int or None
        The block being picked or placed when the run stopped (2 = the first one put on the base).
    failure_stage : str
        "" or "first images", "pick", "place", "seeing the tower".
    heading_sigma_rad : tuple of float
        The task's own standard error of each wrist heading it set (`TowerTask.heading_of`), picks and
        places in turn [rad].
    """

    seed: int
    completed: bool
    blocks: int
    offset_mm: tuple[float, ...]
    yaw_deg: tuple[float, ...]
    cycles: tuple[int, ...]
    wall_s: float
    failure: str = ""
    snapshots: dict = field(default_factory=dict, repr=False)
    failure_kind: str = ""
    failure_block: int | None = None
    failure_stage: str = ""
    heading_sigma_rad: tuple[float, ...] = ()

    @property
    def outside_limits(self) -> tuple[int, ...]:
        """The placed blocks (2 = the first one put on the base) beyond `OFFSET_LIMIT_MM` or `YAW_LIMIT_DEG`."""
        return tuple(k + 2 for k, (o, y) in enumerate(zip(self.offset_mm, self.yaw_deg))
                     if o > OFFSET_LIMIT_MM or y > YAW_LIMIT_DEG)

    @property
    def within_limits(self) -> bool:
        """Completed, and every placed block within the limits."""
        return self.completed and not self.outside_limits

    def as_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "completed": self.completed, "blocks": self.blocks,
                "offset_mm": [round(v, 3) for v in self.offset_mm], "yaw_deg": [round(v, 3) for v in self.yaw_deg],
                "within_limits": self.within_limits, "outside_limits": list(self.outside_limits),
                "cycles": list(self.cycles),
                "mean_cycles": float(np.mean(self.cycles)) if self.cycles else None,
                "heading_sigma_deg": [round(float(np.degrees(v)), 3) for v in self.heading_sigma_rad],
                "wall_s": round(self.wall_s, 2), "failure": self.failure, "failure_kind": self.failure_kind,
                "failure_block": self.failure_block, "failure_stage": self.failure_stage}


def block_under(task: TowerTask, blobs: tuple[BlockBlob, BlockBlob]) -> int:
    """Which simulated block a blob pair shows (for scoring only): the one whose projection is nearest."""
    poses = task.scene.block_poses()
    cam = task.cell.cameras[0]
    top = poses[:, :3] + np.array([0.0, 0.0, 0.5 * task.scene.spec.height_m])
    uv = cam.project(top)
    return task.scene.block_ids[int(np.argmin(np.linalg.norm(uv - blobs[0].centre_uv_px, axis=1)))]


def tower_standing(task: TowerTask, ids: list[int]) -> bool:
    """Whether blocks `ids` (base first) each stand within half a block height of their place in the stack."""
    if task.cell.closed or not ids:
        return False
    poses = task.scene.block_poses()
    h = task.scene.spec.height_m
    for k, b in enumerate(ids):
        z = poses[task.scene.block_ids.index(b), 2]
        if abs(z - (k + 0.5) * h) > 0.5 * h:
            return False
    return True


@dataclass(frozen=True, eq=False)
class TowerReport:
    """Several seeded towers: the JSON of ``estim jacnet tower``."""

    runs: tuple[TowerRun, ...]
    measure_s: float
    wall_s: float

    @property
    def completion_rate(self) -> float:
        """Fraction of the runs whose tower was completed."""
        return float(np.mean([r.completed for r in self.runs]))

    @property
    def within_limits_rate(self) -> float:
        """Fraction of the runs completed with every block within the limits."""
        return float(np.mean([r.within_limits for r in self.runs]))

    @property
    def failures(self) -> dict[str, int]:
        """How many runs stopped for each reason (`TowerRun.failure_kind`)."""
        kinds = [r.failure_kind for r in self.runs if r.failure_kind]
        return {k: kinds.count(k) for k in sorted(set(kinds))}

    def as_dict(self) -> dict[str, Any]:
        offs = [v for r in self.runs for v in r.offset_mm]
        yaws = [v for r in self.runs for v in r.yaw_deg]
        cyc = [v for r in self.runs for v in r.cycles]
        return {"runs": [r.as_dict() for r in self.runs], "completion_rate": self.completion_rate,
                "within_limits_rate": self.within_limits_rate,
                "limits": {"offset_mm": OFFSET_LIMIT_MM, "yaw_deg": YAW_LIMIT_DEG}, "failures": self.failures,
                "mean_offset_mm": float(np.mean(offs)) if offs else None,
                "max_offset_mm": float(np.max(offs)) if offs else None,
                "mean_yaw_deg": float(np.mean(yaws)) if yaws else None,
                "max_yaw_deg": float(np.max(yaws)) if yaws else None,
                "mean_cycles_per_positioning": float(np.mean(cyc)) if cyc else None,
                "n_positionings": len(cyc), "network_measure_s": round(self.measure_s, 2),
                "wall_s": round(self.wall_s, 2)}

    def table(self) -> str:
        """The runs and their summary as a plain-text table (what ``estim jacnet tower`` prints)."""
        d = self.as_dict()
        lines = ["Tower of blocks from vision alone (Valencia 1996, section 5)",
                 f"{'seed':>5} {'done':>5} {'offset per placed block [mm]':>32} {'yaw [deg]':>22}  failure"]
        for r in self.runs:
            note = f"[{r.failure_kind}] {r.failure}" if r.failure else ""
            if r.outside_limits:
                note = (note + "; " if note else "") + "outside the limits: block " + ", ".join(map(str, r.outside_limits))
            lines.append(f"{r.seed:>5} {'yes' if r.completed else 'no':>5} "
                         f"{' '.join(f'{v:5.1f}' for v in r.offset_mm):>32} "
                         f"{' '.join(f'{v:4.1f}' for v in r.yaw_deg):>22}  {note}")

        def f(x: float | None, spec: str) -> str:
            return "-" if x is None else format(x, spec)

        lines.append(f"towers completed: {100 * d['completion_rate']:.0f} % of {len(self.runs)}, within "
                     f"{OFFSET_LIMIT_MM:g} mm and {YAW_LIMIT_DEG:g} deg: {100 * d['within_limits_rate']:.0f} %"
                     + (f" (stopped: {', '.join(f'{k} {n}' for k, n in d['failures'].items())})" if d['failures'] else "")
                     + "; mean offset "
                     f"{f(d['mean_offset_mm'], '.2f')} mm (max {f(d['max_offset_mm'], '.1f')}), mean yaw error "
                     f"{f(d['mean_yaw_deg'], '.2f')} deg (max {f(d['max_yaw_deg'], '.1f')}); "
                     f"{f(d['mean_cycles_per_positioning'], '.2f')} feedback cycles per positioning "
                     f"({d['n_positionings']}); wall {d['wall_s']:.0f} s (network measured in {d['network_measure_s']:.0f} s)")
        return "\n".join(lines)
