"""Reading a written ``.rrd`` back: its blueprint's views and what each view shows.

Used by the tests and handy for a quick check of a recording without the viewer::

    >>> for view in blueprint_views("out/catch.rrd"):          # doctest: +SKIP
    ...     print(view.kind, view.name, view_entities("out/catch.rrd", view))
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import rerun as rr

from estim.errors import DatasetError

# The components that carry the data of an entity (styles such as colours or names do not count).
DATA_COMPONENTS = ("positions", "scalars", "strips", "buffer", "vectors", "centers", "vertex_positions",
                   "image_from_camera", "translation", "text")


@dataclass(frozen=True)
class ViewInfo:
    """One view of a stored blueprint: kind (``3D``, ``2D``, ``TimeSeries``...), name, origin and
    contents rules (``$origin/**``, ``- /world/x/**``...)."""

    kind: str
    name: str
    origin: str
    contents: tuple[str, ...]

    def shows(self, entity: str) -> bool:
        """Whether `entity` (``/world/ball/true``) matches the view's contents (exclusions win)."""
        origin = "/" + self.origin.strip("/")
        included = False
        for rule in self.contents:
            rule = rule.strip()
            sign = "-" if rule.startswith("-") else "+"
            pattern = rule.lstrip("+- ").replace("$origin", origin)
            pattern = "/" + pattern.lstrip("/")
            if pattern.endswith("/**"):
                root = pattern[:-3].rstrip("/")
                hit = entity == root or entity.startswith(root + "/") or root == ""
            else:
                hit = entity == pattern.rstrip("/")
            if hit and sign == "-":
                return False
            included |= hit
        return included


def _reader(path: str | Path) -> rr.chunk.RrdReader:
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"recording {p} does not exist")
    return rr.chunk.RrdReader(p)


def blueprint_views(path: str | Path) -> list[ViewInfo]:
    """The views of the default blueprint stored in `path`, in no particular order."""
    reader = _reader(path)
    blueprints = reader.blueprints()
    if not blueprints:
        raise DatasetError(f"recording {path} holds no blueprint")
    fields: dict[str, dict[str, str]] = defaultdict(dict)
    contents: dict[str, tuple[str, ...]] = {}
    for chunk in reader.stream(store=blueprints[0]):
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "ViewBlueprint:class_identifier" in names:
            for key in ("class_identifier", "display_name", "space_origin"):
                column = f"ViewBlueprint:{key}"
                if column in names:
                    values = [v for v in batch.column(column).to_pylist() if v]
                    if values:
                        fields[chunk.entity_path][key] = values[-1][0]
        if "ViewContents:query" in names:
            values = [v for v in batch.column("ViewContents:query").to_pylist() if v]
            if values:
                contents[chunk.entity_path.rsplit("/", 1)[0]] = tuple(values[-1])
    return [ViewInfo(f.get("class_identifier", "?"), f.get("display_name", ""), f.get("space_origin", "/"),
                     contents.get(view, ("$origin/**",))) for view, f in fields.items()]


def entity_data_rows(path: str | Path) -> dict[str, int]:
    """Per entity path, the number of rows (static or temporal) whose data component is non-empty
    (`DATA_COMPONENTS`; an empty batch that clears a view does not count)."""
    rows: dict[str, int] = defaultdict(int)
    for chunk in _reader(path).stream():
        batch = chunk.to_record_batch()
        data = [n for n in batch.schema.names if n.split(":")[-1] in DATA_COMPONENTS]
        if not data:
            rows.setdefault(chunk.entity_path, 0)
            continue
        columns = [batch.column(n).to_pylist() for n in data]
        rows[chunk.entity_path] += sum(any(col[i] for col in columns) for i in range(batch.num_rows))
    return dict(rows)


def view_entities(path: str | Path, view: ViewInfo | None = None) -> dict[str, dict[str, int]]:
    """Per view name (or for `view` only), the entities it shows with their non-empty data rows."""
    rows = entity_data_rows(path)
    views = [view] if view is not None else blueprint_views(path)
    return {v.name: {e: n for e, n in rows.items() if v.shows(e)} for v in views}
