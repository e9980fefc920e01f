"""OpenCV's FileStorage text formats, read and written without cv2: YAML, XML and JSON.

cv2 writes YAML as a ``%YAML:1.0`` (OpenCV 3-4) or ``%YAML 1.2`` (OpenCV 5)
directive, ``---``, then top-level keys; a matrix is a mapping tagged
``!!opencv-matrix`` with ``rows``, ``cols``, ``dt`` (``d`` double, ``f`` float, with
an optional channel count such as ``2f``) and ``data`` (row-major). XML is an
``<opencv_storage>`` root whose children are the keys; a matrix element has
``type_id="opencv-matrix"`` and ``rows``/``cols``/``dt``/``data`` children, ``data``
holding whitespace-separated numbers; a sequence is the element's text (numbers)
or ``<_>`` children. JSON is an object whose matrices are objects with
``"type_id": "opencv-matrix"`` (cv2 writes non-finite numbers as bare ``.Nan``,
``.Inf``). Each reads to plain Python values, with each matrix as a float array of
shape (rows, cols * channels). Writers produce the same layout.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from estim.errors import DatasetError
from estim.io.rigs import common

_DIRECTIVE = re.compile(r"\A\s*%YAML[: ]?[^\n]*\n")
_MATRIX_KEYS = {"rows", "cols", "dt", "data"}


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader that also builds ``!!opencv-matrix`` and ``!!opencv-nd-matrix`` nodes."""


def _matrix_from(node_value: dict, where: str) -> np.ndarray:
    rows = common.integer(common.require(node_value, "rows", where), f"{where}.rows", min_value=0)
    cols = common.integer(common.require(node_value, "cols", where), f"{where}.cols", min_value=0)
    dt = str(common.require(node_value, "dt", where))
    match = re.fullmatch(r"([1-9]?)([ucwsifdh])", dt)
    if match is None:
        raise DatasetError(f"{where}.dt = {dt!r} is not an OpenCV element type (d, f, 2d, ...)")
    channels = int(match.group(1) or 1)
    data = common.require(node_value, "data", where)
    if not isinstance(data, (list, tuple)):
        data = [] if data is None else [data]
    values = np.array([_as_float(v) for v in data], dtype=float)
    if values.size != rows * cols * channels:
        raise DatasetError(f"{where}.data holds {values.size} numbers, rows x cols x channels = "
                           f"{rows} x {cols} x {channels}")
    return values.reshape(rows, cols * channels)


def _as_float(v: Any) -> float:
    # non-finite or non-numeric entries are kept as NaN here and reported by the key's reader
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    try:
        return float(str(v).strip().replace(".Nan", "nan").replace(".Inf", "inf"))
    except ValueError:
        return float("nan")


class _Matrix(dict):
    """The raw mapping of a tagged matrix, turned into an array once the file's path is known."""


def _construct_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> _Matrix:
    return _Matrix(loader.construct_mapping(node, deep=True))


def _construct_nd_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> _Matrix:
    d = loader.construct_mapping(node, deep=True)
    sizes = d.get("sizes", [])
    sizes = sizes if isinstance(sizes, list) else [sizes]
    return _Matrix({"rows": sizes[0] if sizes else 0, "cols": int(np.prod(sizes[1:])) if len(sizes) > 1 else 1,
                    "dt": d.get("dt"), "data": d.get("data")})


_Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", _construct_matrix)
_Loader.add_constructor("tag:yaml.org,2002:opencv-nd-matrix", _construct_nd_matrix)


def _resolve(value: Any, where: str, seen: dict[int, Any] | None = None) -> Any:
    # YAML aliases share nodes: each is resolved once (`seen`), so that nested aliases
    # (a "billion laughs" file) cost their size in the file, not 9**9 copies
    seen = {} if seen is None else seen
    if id(value) in seen:
        return seen[id(value)]
    if isinstance(value, _Matrix):
        out: Any = _matrix_from(value, where)
    elif isinstance(value, dict):
        out = {k: _resolve(v, f"{where}.{k}", seen) for k, v in value.items()}
    elif isinstance(value, list):
        out = [_resolve(v, f"{where}[{i}]", seen) for i, v in enumerate(value)]
    else:
        return value
    seen[id(value)] = out
    return out


def read_yaml(path: Path, text: str) -> Any:
    """A YAML document (FileStorage's or plain) as Python values; matrices as float arrays.

    The FileStorage directive (``%YAML:1.0``, which PyYAML does not accept) is dropped.
    """
    body = _DIRECTIVE.sub("", text, count=1)
    try:
        doc = yaml.load(body, Loader=_Loader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" (line {mark.line + 1 + (text.count(chr(10), 0, len(text) - len(body)))})" if mark else ""
        raise DatasetError(f"{path}: not valid YAML{line}: {getattr(exc, 'problem', None) or exc}") from None
    return _resolve(doc, str(path)) if doc is not None else None


def _xml_value(el: ET.Element, where: str) -> Any:
    if el.get("type_id") == "opencv-matrix":
        return _matrix_from({c.tag: (c.text or "").split() if c.tag == "data" else (c.text or "").strip()
                             for c in el}, where)
    children = list(el)
    if children:
        if all(c.tag == "_" for c in children):
            return [_xml_value(c, f"{where}[{i}]") for i, c in enumerate(children)]
        return {c.tag: _xml_value(c, f"{where}.{c.tag}") for c in children}
    text = (el.text or "").strip()
    if len(text) >= 2 and text[0] == text[-1] == '"':
        return text[1:-1]
    parts = text.split()
    values = [_scalar(p) for p in parts]
    if len(values) == 1:
        return values[0]
    if values and all(isinstance(v, (int, float)) for v in values):
        return values
    return text


def _scalar(text: str) -> Any:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_xml(path: Path, text: str) -> dict:
    """A FileStorage XML document as a dict of its top-level keys; matrices as float arrays."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise DatasetError(f"{path}: not valid XML: {exc}") from None
    if root.tag != "opencv_storage":
        raise DatasetError(f"{path}: the XML root is <{root.tag}>, not OpenCV's <opencv_storage>")
    return {c.tag: _xml_value(c, f"{path}: {c.tag}") for c in root}


_BARE_NONFINITE = re.compile(r"(?<![\w\"])([-+]?)\.(Nan|Inf)\b")


def json_document(text: str) -> Any | None:
    """`text` parsed as FileStorage JSON (bare ``.Nan``/``.Inf`` allowed), or None if it is not JSON."""
    if not text.lstrip().startswith("{"):
        return None
    fixed = _BARE_NONFINITE.sub(lambda m: "NaN" if m.group(2) == "Nan" else f"{m.group(1)}Infinity", text)
    try:
        return json.loads(fixed)
    except (json.JSONDecodeError, RecursionError):
        return None


def _from_json(value: Any, where: str) -> Any:
    if isinstance(value, dict):
        if value.get("type_id") == "opencv-matrix":
            return _matrix_from(value, where)
        return {k: _from_json(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [_from_json(v, f"{where}[{i}]") for i, v in enumerate(value)]
    return value


def read_json(path: Path, text: str) -> dict:
    """A FileStorage JSON document as a dict of its top-level keys; matrices as float arrays."""
    doc = json_document(text)
    if doc is None:
        raise DatasetError(f"{path}: not valid JSON")
    return _from_json(doc, str(path))


def read(path: Path, text: str) -> dict:
    """A FileStorage file (XML, JSON or YAML, told by its first character) as a dict of top-level keys."""
    head = text.lstrip()[:1]
    if head == "<":
        doc = read_xml(path, text)
    elif head == "{" and json_document(text) is not None:
        doc = read_json(path, text)
    else:
        doc = read_yaml(path, text)
    return common.mapping(doc, f"{path}: the top level")


# ---------------------------------------------------------------------------------------------- writing
def _numbers_text(values: np.ndarray, per_line: int) -> list[str]:
    items = [common.fmt(v) for v in np.asarray(values, dtype=float).reshape(-1)]
    return [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)] or [""]


def dumps_yaml(entries: list[tuple[str, Any]]) -> str:
    """FileStorage YAML of ``(key, value)`` pairs: ints, floats, strings, and float matrices (2-D arrays)."""
    lines = ["%YAML:1.0", "---"]
    for key, value in entries:
        if isinstance(value, np.ndarray):
            chunks = _numbers_text(value, 4)
            lines += [f"{key}: !!opencv-matrix", f"   rows: {value.shape[0]}", f"   cols: {value.shape[1]}",
                      "   dt: d", f"   data: [ {(',' + chr(10) + '       ').join(chunks)} ]"]
        elif isinstance(value, str):
            lines.append(f"{key}: \"{_escaped(value)}\"")
        elif isinstance(value, float):
            lines.append(f"{key}: {common.fmt(value)}")
        else:
            lines.append(f"{key}: {int(value)}")
    return "\n".join(lines) + "\n"


def dumps_xml(entries: list[tuple[str, Any]]) -> str:
    """FileStorage XML of ``(key, value)`` pairs, as `dumps_yaml`."""
    lines = ['<?xml version="1.0"?>', "<opencv_storage>"]
    for key, value in entries:
        if isinstance(value, np.ndarray):
            data = "\n    ".join(" ".join(c.split(", ")) for c in _numbers_text(value, 4))
            lines += [f'<{key} type_id="opencv-matrix">', f"  <rows>{value.shape[0]}</rows>",
                      f"  <cols>{value.shape[1]}</cols>", "  <dt>d</dt>", f"  <data>\n    {data}</data></{key}>"]
        elif isinstance(value, str):
            text = value.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            lines.append(f'<{key}>"{text}"</{key}>')
        elif isinstance(value, float):
            lines.append(f"<{key}>{common.fmt(value)}</{key}>")
        else:
            lines.append(f"<{key}>{int(value)}</{key}>")
    lines.append("</opencv_storage>")
    return "\n".join(lines) + "\n"


def _escaped(s: str) -> str:
    return s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
