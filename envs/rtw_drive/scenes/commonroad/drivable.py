"""Lane and drivable-area polygons of a lanelet network without hairline gaps or slivers at the joins.

Real lanelet maps rarely join exactly: neighbouring lanelets are digitised separately, so their shared boundaries
miss each other by millimetres to centimetres, leaving hairline gaps (a corner there is in no polygon) and slivers
(overlaps, or holes in the union) side by side, end to end, at splits and at merges. NAVSIM's drivable-area test
takes every polygon on its own and a point on a polygon's boundary as outside it (docs/scoring.md section 3), so such
seams put a car that drives on the road "off road". Two steps, both within ``tolerance`` (:data:`MAP_TOLERANCE`,
5 cm), remove them:

1. :func:`snap_boundaries`: the boundaries of lanelets that come within ``tolerance`` of each other are snapped
   together, so that where two lanelets meet, their polygons share one edge (lane polygons tile the road).
2. :func:`drivable_pieces`: the union of the lanelet polygons is closed morphologically (grown by
   ``tolerance / 2``, united, shrunk by ``tolerance / 2``): what is narrower than ``tolerance`` (left-over seams,
   notches) is filled, every other edge stays where it was, so the road is not widened. Each resulting piece is
   one connected road surface, so a car anywhere on the road has its four corners strictly inside one polygon.

:func:`closing_stats` measures what the two steps changed (area added, widest added piece, seams closed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon

#: metres: boundaries of neighbouring lanelets closer than this are snapped together, gaps narrower than this closed
MAP_TOLERANCE = 0.05
#: m^2: polygon pieces and holes smaller than this (round-off of the union) are dropped
_MIN_AREA = 1e-3


def check_tolerance(tolerance: float) -> float:
    """``tolerance`` as a float, or a ``ValueError`` naming ``map_tolerance`` if it is not in [0, 0.5] m."""
    tol = float(tolerance)
    if not np.isfinite(tol) or not 0.0 <= tol <= 0.5:
        raise ValueError(f"map_tolerance must be a distance in [0, 0.5] metres, got {tolerance!r}")
    return tol


def _polygon_parts(geom: shapely.Geometry) -> list[Polygon]:
    return [g for g in shapely.get_parts(geom) if g.geom_type == "Polygon" and not g.is_empty]


def lanelet_polygon(left: np.ndarray, right: np.ndarray) -> shapely.Geometry:
    """The area between a lanelet's left and right boundaries (repaired with ``make_valid`` where the ring crosses
    itself)."""
    poly = Polygon(np.vstack([np.asarray(left, dtype=np.float64), np.asarray(right, dtype=np.float64)[::-1]]))
    if not poly.is_valid:
        poly = shapely.union_all(_polygon_parts(shapely.make_valid(poly)))
    return poly


def _dedup(xy: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-9])
    return xy[keep]


def snap_boundaries(
    boundaries: Mapping[int, tuple[np.ndarray, np.ndarray]], tolerance: float = MAP_TOLERANCE
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The lanelet boundaries with those of neighbouring lanelets snapped together within ``tolerance``.

    Every pair of lanelets whose areas come within ``tolerance`` of each other (side by side, end to end, at
    splits and merges) has each pair of their boundaries that come that close snapped both ways with
    ``shapely.snap`` (vertices onto the other line's vertices, the other line's vertices inserted into the
    segments): where two boundaries run together they become the same polyline, and the polygons share an edge
    instead of leaving a gap or an overlap. Pairs are taken in id order, so the result is deterministic. A
    boundary that chained snaps would move by more than ``tolerance`` is instead snapped once against the original
    boundaries of its neighbours, so that no boundary moves farther than ``tolerance`` (Hausdorff distance).

    :param boundaries: lanelet id -> (left (N, 2), right (M, 2)) boundary polylines
    :param tolerance: metres (0: boundaries returned as given)
    :return: lanelet id -> (left, right)
    """
    ids = sorted(boundaries)
    given = {i: tuple(np.asarray(b, dtype=np.float64) for b in boundaries[i]) for i in ids}
    if tolerance <= 0 or len(ids) < 2:
        return {i: (given[i][0], given[i][1]) for i in ids}
    original = {i: [shapely.LineString(b) for b in given[i]] for i in ids}
    lines = {i: list(v) for i, v in original.items()}
    polys = [lanelet_polygon(*given[i]) for i in ids]
    first, second = shapely.STRtree(polys).query(polys, predicate="dwithin", distance=tolerance)
    pairs = sorted({(ids[a], ids[b]) for a, b in zip(first.tolist(), second.tolist(), strict=True) if a < b})
    neighbours: dict[int, list[int]] = {i: [] for i in ids}
    for i, j in pairs:
        neighbours[i].append(j)
        neighbours[j].append(i)
        for p in range(2):
            for q in range(2):
                a, b = lines[i][p], lines[j][q]
                if shapely.dwithin(a, b, tolerance):
                    a = shapely.snap(a, b, tolerance)
                    lines[i][p], lines[j][q] = a, shapely.snap(b, a, tolerance)
    out = {}
    for i in ids:
        pair = []
        for k in range(2):
            line = lines[i][k]
            if shapely.hausdorff_distance(line, original[i][k]) > tolerance:
                reference = shapely.union_all([g for j in neighbours[i] for g in original[j]])
                line = shapely.snap(original[i][k], reference, tolerance)
            xy = _dedup(shapely.get_coordinates(line))
            pair.append(xy if len(xy) >= 2 else given[i][k])
        out[i] = (pair[0], pair[1])
    return out


def drivable_pieces(polygons: Sequence[shapely.Geometry], tolerance: float = MAP_TOLERANCE) -> list[Polygon]:
    """The union of ``polygons`` with gaps and slivers narrower than ``tolerance`` closed, as connected pieces.

    Morphological closing: every polygon grown by ``tolerance / 2``, the union shrunk by ``tolerance / 2``, then
    united with the plain union (so the result holds every input polygon exactly). Closing fills only what is
    narrower than ``tolerance``; an edge with nothing within ``tolerance`` stays where it was.

    :param polygons: lanelet polygons
    :param tolerance: metres (0: the plain union)
    :return: polygons with holes, one per connected piece, largest first
    """
    polys = [p for p in polygons if not p.is_empty]
    if not polys:
        return []
    union = shapely.union_all(polys)
    if tolerance > 0:
        r = tolerance / 2.0
        closed = shapely.buffer(shapely.union_all(shapely.buffer(polys, r, quad_segs=8)), -r, quad_segs=8)
        union = shapely.union_all([closed, union])
    pieces = [
        Polygon(g.exterior, [h for h in g.interiors if Polygon(h).area >= _MIN_AREA])
        for g in _polygon_parts(union)
        if g.area >= _MIN_AREA
    ]
    return sorted(pieces, key=lambda g: -g.area)


def closing_stats(
    raw: Sequence[shapely.Geometry], pieces: Sequence[shapely.Geometry], tolerance: float = MAP_TOLERANCE
) -> dict[str, float]:
    """What :func:`snap_boundaries` and :func:`drivable_pieces` changed, for reports and tests.

    :param raw: the lanelet polygons as given (before snapping)
    :param pieces: the drivable pieces built from them
    :param tolerance: the tolerance used
    :return: ``raw_parts`` / ``parts`` (connected pieces), ``raw_holes`` / ``holes``, ``raw_area`` / ``area``
        (m^2), ``added_area`` / ``removed_area`` (m^2, pieces-minus-raw and raw-minus-pieces), ``added_pieces``,
        ``max_added_width`` (m: twice the largest inscribed radius of any added piece, i.e. the widest seam that
        was closed; at most about ``2 * tolerance`` where snapping and closing both act) and ``max_removed_width``
        (m: the same for what snapping took off a lanelet edge; at most ``tolerance``)
    """
    union = shapely.union_all([p for p in raw if not p.is_empty])
    result = shapely.union_all(list(pieces)) if len(pieces) else Polygon()
    added = [g for g in _polygon_parts(shapely.difference(result, union)) if g.area > 1e-9]
    removed = [g for g in _polygon_parts(shapely.difference(union, result)) if g.area > 1e-9]

    def widest(parts: list[Polygon]) -> float:
        return max((2.0 * shapely.maximum_inscribed_circle(g, tolerance / 50.0 or 1e-3).length for g in parts), default=0.0)

    raw_parts = [g for g in _polygon_parts(union) if g.area >= _MIN_AREA]
    return {
        "raw_parts": float(len(raw_parts)),
        "parts": float(len(pieces)),
        "raw_holes": float(sum(len(g.interiors) for g in raw_parts)),
        "holes": float(sum(len(g.interiors) for g in pieces)),
        "raw_area": float(union.area),
        "area": float(result.area),
        "added_area": float(sum(g.area for g in added)),
        "removed_area": float(sum(g.area for g in removed)),
        "added_pieces": float(len(added)),
        "max_added_width": widest(added),
        "max_removed_width": widest(removed),
    }
