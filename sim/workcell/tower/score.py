"""Scoring a tower against the simulator's truth: per-run and per-report results.

The task never sees these numbers: the truth only scores it. Per placed block, the horizontal
offset of its centre from the block below [mm] and the yaw difference modulo the top's symmetry
(`BlockSpec.yaw_symmetry_rad`: 90 deg, square tops) [deg]; a tower is complete when every block
stands on the one below (within half a block height of its place).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.workcell.block_vision import BlockBlob
from sim.workcell.blocks import BlockSpec

if TYPE_CHECKING:
    from sim.workcell.tower.task import TowerTask

__all__ = ["TowerReport", "TowerRun", "block_under", "tower_standing", "yaw_difference_rad"]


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
        "" or why the run stopped.
    snapshots : dict
        Camera images (left, right) at "pick", "midway" and "end" (uint8 (2, H, W, 3)), for figures.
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

    def as_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "completed": self.completed, "blocks": self.blocks,
                "offset_mm": [round(v, 3) for v in self.offset_mm], "yaw_deg": [round(v, 3) for v in self.yaw_deg],
                "cycles": list(self.cycles),
                "mean_cycles": float(np.mean(self.cycles)) if self.cycles else None,
                "wall_s": round(self.wall_s, 2), "failure": self.failure}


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

    def as_dict(self) -> dict[str, Any]:
        offs = [v for r in self.runs for v in r.offset_mm]
        yaws = [v for r in self.runs for v in r.yaw_deg]
        cyc = [v for r in self.runs for v in r.cycles]
        return {"runs": [r.as_dict() for r in self.runs], "completion_rate": self.completion_rate,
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
            lines.append(f"{r.seed:>5} {'yes' if r.completed else 'no':>5} "
                         f"{' '.join(f'{v:5.1f}' for v in r.offset_mm):>32} "
                         f"{' '.join(f'{v:4.1f}' for v in r.yaw_deg):>22}  {r.failure}")

        def f(x: float | None, spec: str) -> str:
            return "-" if x is None else format(x, spec)

        lines.append(f"towers completed: {100 * d['completion_rate']:.0f} % of {len(self.runs)}; mean offset "
                     f"{f(d['mean_offset_mm'], '.2f')} mm (max {f(d['max_offset_mm'], '.1f')}), mean yaw error "
                     f"{f(d['mean_yaw_deg'], '.2f')} deg (max {f(d['max_yaw_deg'], '.1f')}); "
                     f"{f(d['mean_cycles_per_positioning'], '.2f')} feedback cycles per positioning "
                     f"({d['n_positionings']}); wall {d['wall_s']:.0f} s (network measured in {d['network_measure_s']:.0f} s)")
        return "\n".join(lines)
