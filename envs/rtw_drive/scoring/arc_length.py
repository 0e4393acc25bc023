"""Arc length of a point's projection onto a polyline, with ties settled toward the line's start
(docs/scoring.md sections 3 and 4).

Progress (EP and PDM-Closed's selection) is the arc length, along the route centreline, of the centreline point
nearest to the ego box centre; PDM-Closed's IDM also places the ego and the obstacles on its paths this way.
GEOS, under shapely's ``line_locate_point`` and NAVSIM's ``LineString.project``, defines that point as the
nearest one *closest to the start of the line* when several are equally near. Its loop keeps a segment only if
it is strictly nearer than the best so far, so on a line that runs back over itself (a route that enters one
connector, returns and takes another) the outcome of an exact tie between a segment and its reversed copy
depends on the last bit of two rounded distances: the answers then differ by twice the overlap's length.

:func:`locate_on_line` gives GEOS's answer where the line neither overlaps nor crosses itself (no tie off a
shared vertex is possible there) and otherwise the defined one: the first segment whose distance is within
:data:`TIE_TOLERANCE` of the smallest.
"""

from __future__ import annotations

import numpy as np
import shapely

#: Segments this much farther (m) from a point than the nearest one still count as equally near.
TIE_TOLERANCE = 1e-9


def first_nearest_arc(coords: np.ndarray, xy: np.ndarray, tolerance: float = TIE_TOLERANCE) -> np.ndarray:
    """Arc lengths along the polyline ``coords`` (V, 2) of its nearest points to ``xy`` (..., 2), the one nearest the
    line's start among those within ``tolerance`` of the smallest distance."""
    coords = np.asarray(coords, dtype=np.float64).reshape(-1, 2)
    xy = np.asarray(xy, dtype=np.float64)
    shape = xy.shape[:-1]
    p = xy.reshape(-1, 1, 2)
    if len(coords) < 2:
        return np.zeros(shape)
    a, d = coords[:-1], np.diff(coords, axis=0)
    len2 = np.einsum("ij,ij->i", d, d)
    length = np.sqrt(len2)
    start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    r = np.einsum("kij,ij->ki", p - a, d) / np.where(len2 > 0.0, len2, 1.0)
    r = np.clip(np.where(len2 > 0.0, r, 0.0), 0.0, 1.0)  # (P, S) position on each segment
    gap = p - (a + r[..., None] * d)
    dist = np.hypot(gap[..., 0], gap[..., 1])
    seg = np.argmax(dist <= dist.min(axis=1, keepdims=True) + tolerance, axis=1)
    rows = np.arange(len(seg))
    return (start[seg] + r[rows, seg] * length[seg]).reshape(shape)


def locate_on_line(lines: shapely.Geometry | np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Arc lengths of the points ``xy`` (..., 2) projected onto ``lines`` (one LineString, or an array broadcasting
    with ``xy.shape[:-1]``), ties toward each line's start (module docstring)."""
    xy = np.asarray(xy, dtype=np.float64)
    lines = np.asarray(lines, dtype=object)
    shape = np.broadcast_shapes(lines.shape, xy.shape[:-1])
    flat_lines = np.broadcast_to(lines, shape).ravel()
    flat_xy = np.broadcast_to(xy, (*shape, 2)).reshape(-1, 2)
    out = np.asarray(shapely.line_locate_point(flat_lines, shapely.points(flat_xy)), dtype=np.float64).reshape(-1)
    if not len(out):
        return out.reshape(shape)
    ids = np.fromiter(map(id, flat_lines), dtype=np.int64, count=len(flat_lines))
    _, first, inverse = np.unique(ids, return_index=True, return_inverse=True)
    for u in np.flatnonzero(~shapely.is_simple(flat_lines[first])):
        line = flat_lines[first[u]]
        rows = np.flatnonzero(inverse.reshape(-1) == u)
        out[rows] = first_nearest_arc(shapely.get_coordinates(line), flat_xy[rows])
    return out.reshape(shape)
