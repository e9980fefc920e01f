"""What a benchmark returns: named rows of measured values, printed as a table or saved as JSON.

Every ``estim bench ...`` command returns a `BenchReport`; ``--json`` writes
`BenchReport.as_dict` (``title``, ``machine``, ``results``: one ``{name, value, unit,
note}`` per row), the table is `BenchReport.table`.
"""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass, field

__all__ = ["BenchReport", "BenchRow", "machine_info"]


@dataclass(frozen=True)
class BenchRow:
    """One measured value: its name, the number, its unit and a note (a target, a ratio)."""

    name: str
    value: float
    unit: str
    note: str = ""


@dataclass(frozen=True)
class BenchReport:
    """The rows of one benchmark, the machine they were measured on, and a title."""

    rows: tuple[BenchRow, ...]
    machine: dict[str, str] = field(default_factory=dict)
    title: str = "estim bench"

    def table(self) -> str:
        """The rows as an aligned text table under a title line naming the machine."""
        width = max(len(r.name) for r in self.rows)
        lines = [f"{self.title}  ({self.machine.get('cpu', '?')}, {self.machine.get('cores', '?')} cores)"]
        for r in self.rows:
            lines.append(f"  {r.name:<{width}}  {r.value:>14.4g} {r.unit:<12} {r.note}")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, object]:
        """``{"title", "machine", "results": [{"name", "value", "unit", "note"}, ...]}`` (JSON-ready)."""
        return {"title": self.title, "machine": self.machine,
                "results": [{"name": r.name, "value": r.value, "unit": r.unit, "note": r.note} for r in self.rows]}


def machine_info() -> dict[str, str]:
    """The processor (or machine type) and the number of CPU cores, as a report's ``machine``."""
    return {"cpu": platform.processor() or platform.machine(), "cores": str(os.cpu_count())}
