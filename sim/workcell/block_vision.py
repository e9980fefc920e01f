"""Finding blocks in one camera image: a fixed threshold, blobs, the hull, the vertical axis, the edge A-B.

Valencia 1996, section 5 (`docs/sources.md`): the blocks are found by a fixed
threshold (white blocks, black table), as blobs; the vertical axis of a block's
image is taken through the centre of its convex hull (the paper: "moments or the
convex hull's centre"; the hull's centre is not moved by the gripper's rod and
pad, which cut holes into a held block's blob), and the visual target is that
axis' horizontal coordinate at the height of the block's top (the blob's top
row). The block's orientation in the image is the slope of the edge A-B of a
polygon fitted to the blob: A is the hull's top-most vertex (the far top corner
of the box), B the first vertex on either side of it on the simplified hull at
least 8 px from A (sides shorter than 5 px, or flat and short, merged first, and
a shorter side at A passed over: a corner's tip, trimmed by the threshold; the
two edges from A are the two horizontal directions of the box's top). Each
edge's angle is refined by a total-least-squares line through the blob's
boundary pixels along the middle of the edge (the corners' anti-aliasing left
out), refitted with the band of pixels following the fitted line. With
``subpixel`` (images whose edge pixels' grey is the part of them the block
covers) it is then fitted again to the edge's grey-level crossings, to a
fraction of a pixel: measured against the projected truth over 25 scenes (315
edges within 60 deg of horizontal), the image angle to 0.04 deg (median), 0.12 deg
(90 %), 0.7 deg (99 %), where the binary edge gives 1.1, 3.0 and 6.1 deg.

`find_blocks` works on a whole image or on a window of it (`offset_uv_px`: the
window's top-left pixel); blobs that touch the window's border are returned with
``cut=True`` (their hull may continue outside), so that the caller can widen
the window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError

from estim.errors import InvalidInputError
from estim.typing import FloatArray, NDArray
from sim.detect import check_image

__all__ = ["BlockBlob", "find_blocks", "wrap_line_angle"]

_EIGHT = np.ones((3, 3), dtype=bool)
#: Shortest side of the fitted polygon [px]: shorter ones are a corner's tip trimmed by the threshold.
_MIN_EDGE_PX = 5.0
#: Shortest edge from the top vertex A [px]: a shorter side there is a trimmed corner's tip.
_MIN_EDGE_FROM_A_PX = 8.0
#: Least scatter [px] of an edge's grey-level crossings taken for its standard error (straight crossings
#: of a rendered edge can line up closer than the edge is known).
_MIN_CROSSING_SIGMA_PX = 0.02


def wrap_line_angle(a: float | FloatArray) -> float | FloatArray:
    """An image line's angle wrapped to (-pi/2, pi/2] [rad] (lines have no direction)."""
    return np.pi / 2 - np.mod(np.pi / 2 - np.asarray(a), np.pi)


def _simplify(poly: FloatArray, tol: float) -> FloatArray:
    """Douglas-Peucker on a closed polygon (M, 2): vertices farther than `tol` [px] from the simplified outline."""
    if poly.shape[0] <= 3:
        return poly
    # split at the two mutually farthest vertices, simplify both chains
    d = np.linalg.norm(poly[:, None] - poly[None], axis=2)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    i, j = min(i, j), max(i, j)

    def chain(pts: FloatArray) -> list[int]:
        keep = [0, pts.shape[0] - 1]
        stack = [(0, pts.shape[0] - 1)]
        while stack:
            a, b = stack.pop()
            if b <= a + 1:
                continue
            ab = pts[b] - pts[a]
            n = np.array([-ab[1], ab[0]]) / max(np.linalg.norm(ab), 1e-12)
            dist = np.abs((pts[a + 1:b] - pts[a]) @ n)
            k = int(np.argmax(dist))
            if dist[k] > tol:
                m = a + 1 + k
                keep.append(m)
                stack += [(a, m), (m, b)]
        return sorted(keep)

    first = poly[i:j + 1]
    second = np.concatenate([poly[j:], poly[:i + 1]])
    k1 = [i + k for k in chain(first)]
    k2 = [(j + k) % poly.shape[0] for k in chain(second)]
    idx = list(dict.fromkeys(k1 + k2[1:-1]))
    return poly[np.array(idx)]


def _merge_short(poly: FloatArray, min_px: float, flat_fraction: float = 0.35,
                 flat_rad: float = math.radians(20.0)) -> FloatArray:
    """Replace each pair of neighbouring polygon vertices joined by a short side by their mean.

    Short: under `min_px` [px], or, for a side within `flat_rad` of horizontal, under `flat_fraction` of
    the polygon's longest side. The threshold trims a sharp corner's tip into a short flat (or bevelled)
    segment whose two ends both survive the simplification (an obtuse top corner leaves a horizontal run
    several pixels long); left as they are, the "edge" from the top vertex A would be that segment (e.g.
    exactly horizontal) instead of the block's edge. A true top edge that short is nearly end-on to the
    camera, i.e. steep in the image, not flat.
    """
    pts = [p for p in poly]
    changed = True
    while changed and len(pts) > 3:
        changed = False
        longest = max(float(np.linalg.norm(pts[(k + 1) % len(pts)] - pts[k])) for k in range(len(pts)))
        for k in range(len(pts)):
            a, b = pts[k], pts[(k + 1) % len(pts)]
            d = b - a
            length = float(np.linalg.norm(d))
            flat = abs(math.atan2(abs(d[1]), abs(d[0]))) < flat_rad
            if length < min_px or (flat and length < flat_fraction * longest):
                pts[k] = 0.5 * (a + b)
                del pts[(k + 1) % len(pts)]
                changed = True
                break
    return np.array(pts)


def _polygon_centroid(poly: FloatArray) -> FloatArray:
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-9:
        return poly.mean(axis=0)
    return np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6.0 * area)


@dataclass(frozen=True, eq=False)
class BlockBlob:
    """One block as one camera sees it (pixel coordinates of the full image).

    Attributes
    ----------
    centre_uv_px : array (2,)
        Centre of the convex hull [px]: its u is the block's vertical axis.
    top_v_px : float
        The blob's top row [px] (the block's top in the image).
    hull_uv_px : array (M, 2)
        The simplified hull polygon [px], counter-clockwise in (u, v).
    edge_angles_rad : array (2,)
        Angles of the two edges from the top vertex A, wrapped to (-pi/2, pi/2] [rad].
    edge_ends_uv_px : array (2, 2)
        Where they end: the hull vertices B before and after A (past a trimmed corner's tip) [px].
    edge_sigma_rad : array (2,)
        Standard errors of the two angles [rad] (``subpixel``: from the grey-level crossings' scatter).
    area_px : int
    bbox_px : (u0, v0, u1, v1)
        Inclusive pixel bounds.
    cut : bool
        The blob touches the border of the image or window it was found in.
    """

    centre_uv_px: FloatArray
    top_v_px: float
    hull_uv_px: FloatArray
    edge_angles_rad: FloatArray
    edge_ends_uv_px: FloatArray
    edge_sigma_rad: FloatArray
    area_px: int
    bbox_px: tuple[int, int, int, int]
    cut: bool

    @property
    def target_uv_px(self) -> FloatArray:
        """The paper's visual target: the axis' u at the block's top v [px], (2,)."""
        return np.array([self.centre_uv_px[0], self.top_v_px])


def _edge_angle(boundary_uv: FloatArray, a: FloatArray, b: FloatArray, iterations: int = 3) -> float:
    """Angle of the edge from vertex `a` towards `b`: a total-least-squares line through the boundary
    pixels within 1.5 px of it along its middle (15-85 % of the way), refitted a few times (the band
    following the fitted line): where `b` is not quite the edge's far corner (a block below that shows
    past the top block's corner), the fit walks back onto the edge's own pixels."""
    ab = b - a
    length = float(np.linalg.norm(ab))
    d = ab / length
    anchor = a
    for _ in range(iterations):
        n = np.array([-d[1], d[0]])
        t = (boundary_uv - a) @ d / length
        near = (t > 0.15) & (t < 0.85) & (np.abs((boundary_uv - anchor) @ n) < 1.5)
        pts = boundary_uv[near]
        if pts.shape[0] < 4:
            break
        anchor = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - anchor, full_matrices=False)  # total least squares: the principal direction
        d = vt[0] if vt[0] @ d >= 0 else -vt[0]
    return float(wrap_line_angle(math.atan2(d[1], d[0])))


def _edge_end(poly: FloatArray, top: int, step: int) -> FloatArray:
    """The end B of an edge from the polygon's top vertex A (index `top`): the first vertex in direction
    `step` (-1 or +1) at least `_MIN_EDGE_FROM_A_PX` from A (a side shorter than that at A is what is left
    of a corner's tip, not one of the top's edges), else the next one."""
    n = len(poly)
    for k in range(1, n):
        b = poly[(top + step * k) % n]
        if np.linalg.norm(b - poly[top]) >= _MIN_EDGE_FROM_A_PX:
            return b
    return poly[(top + step) % n]


def _edge_extent(boundary_uv: FloatArray, a: FloatArray, d: FloatArray, gap_px: float = 2.5) -> float:
    """How far [px] the boundary pixels run from `a` along the line of direction `d` (within 1.5 px of it)
    before a gap of more than `gap_px`: the edge's length, whichever hull vertex ends it."""
    n = np.array([-d[1], d[0]])
    rel = boundary_uv - a
    t = np.sort((rel @ d)[(np.abs(rel @ n) < 1.5) & (rel @ d > -1.0)])
    if t.size == 0:
        return 0.0
    gaps = np.nonzero(np.diff(t) > gap_px)[0]
    return float(t[gaps[0]] if gaps.size else t[-1])


def _edge_angle_grey(level: FloatArray, boundary_uv: FloatArray, centre: FloatArray, a: FloatArray, angle: float,
                     toward: FloatArray, half_px: int = 3, iterations: int = 3) -> tuple[float, float | None]:
    """Angle of the edge from `a` at `angle` (the binary fit, pointing towards `toward`) from the grey image:
    across the edge's middle (20-80 % of its length, `_edge_extent`), each pixel column (an edge nearer
    horizontal) or row (nearer vertical) crossing it gives the edge's position as the sum of the normalised
    grey levels `level` (0 black .. 1 white) over `half_px` pixels either side of the current line (a pixel's
    grey is the part of it the block covers, so their sum is the covered length); a total-least-squares line
    through those positions, refitted `iterations` times. Profiles with anything but black at their outer end
    and white at their inner end (a corner, another blob) are left out. Returns the angle [rad] and its
    standard error [rad] (the positions' scatter about the line over their spread along it); `angle` and
    None where fewer than 4 profiles are clean."""
    h, w = level.shape
    d = np.array([math.cos(angle), math.sin(angle)])
    if d @ (toward - a) < 0:
        d = -d
    length = max(float(np.linalg.norm(toward - a)), _edge_extent(boundary_uv, a, d))
    anchor = a.astype(np.float64)
    out: tuple[float, float | None] = (angle, None)
    for _ in range(iterations):
        horizontal = abs(d[0]) >= abs(d[1])
        ax, ox = (0, 1) if horizontal else (1, 0)  # step along axis `ax`, read the profile along `ox`
        p0, p1 = a + 0.2 * length * d, a + 0.8 * length * d
        lo, hi = sorted((p0[ax], p1[ax]))
        # which side of the edge is inside: the block's centre's
        inside_up = (centre[ox] - (anchor[ox] + (centre[ax] - anchor[ax]) * d[ox] / d[ax])) > 0
        pts = []
        for s in range(math.ceil(lo), math.floor(hi) + 1):
            e0 = anchor[ox] + (s - anchor[ax]) * d[ox] / d[ax]  # the line's crossing of this column / row
            k0, k1 = round(e0) - half_px, round(e0) + half_px
            if k0 < 0 or k1 >= (h if horizontal else w) or not 0 <= s < (w if horizontal else h):
                continue
            prof = level[k0:k1 + 1, s] if horizontal else level[s, k0:k1 + 1]
            outer, inner = (prof[0], prof[-1]) if inside_up else (prof[-1], prof[0])
            if outer > 0.05 or inner < 0.95:
                continue
            covered = float(prof.sum())
            e = (k1 + 0.5 - covered) if inside_up else (k0 - 0.5 + covered)
            pts.append((s, e) if horizontal else (e, s))
        if len(pts) < 4:
            return out
        pts_a = np.array(pts, dtype=np.float64)
        anchor = pts_a.mean(axis=0)
        _, sv, vt = np.linalg.svd(pts_a - anchor, full_matrices=False)
        d = vt[0] if vt[0] @ d >= 0 else -vt[0]
        scatter = max(float(sv[1]) / math.sqrt(max(len(pts) - 2, 1)), _MIN_CROSSING_SIGMA_PX)
        out = (float(wrap_line_angle(math.atan2(d[1], d[0]))), scatter / float(sv[0]))
    return out


def find_blocks(
    image: NDArray[np.uint8],
    *,
    threshold: int = 200,
    min_area_px: int = 40,
    offset_uv_px: tuple[int, int] = (0, 0),
    top_rows: int | None = None,
    subpixel: bool = False,
) -> tuple[BlockBlob, ...]:
    """White blobs of a camera image (module docstring), largest first.

    Parameters
    ----------
    image : uint8 array (H, W, 3)
        An RGB image, or a window of one.
    threshold : int
        A pixel is a block pixel iff all three channels are >= this [0..255].
    min_area_px : int
        Smaller blobs are ignored [px].
    offset_uv_px : (int, int)
        Pixel (u, v) of the image's top-left corner in the full image.
    top_rows : int, optional
        For a stack of blocks: the hull (centre, edges) of each blob's top `top_rows`
        rows only, i.e. of the top block when `top_rows` is one block's height in the image.
    subpixel : bool
        Refine the edges' angles on the grey image (`_edge_angle_grey`): for images whose edge
        pixels' grey says how much of them the block covers (a pixel-integrating sensor,
        `sim.workcell.tower.BlockEyes.fine`).
    """
    img = check_image(image, "image")
    if isinstance(threshold, bool) or not (0 < float(threshold) <= 255):
        raise InvalidInputError(f"threshold must lie in (0, 255], got {threshold!r}")
    mask = img.min(axis=2) >= threshold  # the fixed threshold (white on black)
    labels, n = ndimage.label(mask, structure=_EIGHT)
    if n == 0:
        return ()
    h, w = mask.shape
    off = np.array(offset_uv_px, dtype=np.float64)
    boundary = mask & ~ndimage.binary_erosion(mask, structure=_EIGHT)
    out = []
    level = None
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        rows, cols = sl
        sub = labels[sl] == k
        area = int(sub.sum())
        if area < min_area_px:
            continue
        if top_rows is not None and sub.shape[0] > top_rows:
            sub = sub.copy()
            sub[int(top_rows):] = False  # the top block of a stack
        vv, uu = np.nonzero(sub & boundary[sl])
        pts = np.column_stack([uu + cols.start, vv + rows.start]).astype(np.float64)
        try:
            hull = ConvexHull(pts)
        except QhullError:
            continue
        poly = _merge_short(_simplify(pts[hull.vertices], 1.0), _MIN_EDGE_PX)
        top = int(np.argmin(poly[:, 1]))
        a = poly[top]
        ends = np.array([_edge_end(poly, top, -1), _edge_end(poly, top, +1)])
        angles = np.array([_edge_angle(pts, a, ends[0]), _edge_angle(pts, a, ends[1])])
        # a binary edge L px long: its angle to about half a pixel over L
        sigmas = np.array([0.5 / max(float(np.linalg.norm(e - a)), 1.0) for e in ends])
        if subpixel:
            if level is None:
                g = img.min(axis=2).astype(np.float64)
                black = float(np.median(g[~mask])) if (~mask).any() else 0.0
                level = np.clip((g - black) / (255.0 - black), 0.0, 1.0)
            c = _polygon_centroid(pts[hull.vertices])
            for j in (0, 1):
                ang, sig = _edge_angle_grey(level, pts, c, a, angles[j], ends[j])
                if sig is not None:
                    angles[j], sigmas[j] = ang, sig
        cut = rows.start == 0 or cols.start == 0 or rows.stop == h or cols.stop == w
        out.append(BlockBlob(
            centre_uv_px=_polygon_centroid(pts[hull.vertices]) + off, top_v_px=float(rows.start) + off[1],
            hull_uv_px=poly + off, edge_angles_rad=angles, edge_ends_uv_px=ends + off, edge_sigma_rad=sigmas,
            area_px=area,
            bbox_px=(int(cols.start + off[0]), int(rows.start + off[1]), int(cols.stop - 1 + off[0]),
                     int(rows.stop - 1 + off[1])), cut=bool(cut)))
    out.sort(key=lambda b: -b.area_px)
    return tuple(out)
