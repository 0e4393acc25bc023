"""Vectorised geometry helpers for the batched scorer (docs/scoring.md sections 1 and 3).

Everything here works on numpy arrays of any leading shape, so that one call handles all plans of all
scenes at once:

- :func:`wrap_angle`, :func:`interpolate_plan` (8 poses plus the t = 0 pose -> 41 poses at 10 Hz: linear in
  x, y and in the unwrapped heading; :func:`interpolate_plan_fields` gives them field-major, as the tracker reads);
- ego boxes from rear-axle poses (:func:`ego_box_centers`, :func:`ego_corners`; corner order front-left,
  rear-left, rear-right, front-right as nuPlan, so corners 0 and 3 span the front edge);
- :func:`obb_intersect`: the separating-axis test for two oriented boxes (touching counts as contact);
- map polygons built the same way for the batched scorer and anyone else (:func:`lane_polygon`,
  :func:`drivable_union`);
- :class:`GridMask`: an exact point-in-region query that answers most points with one array lookup.

:class:`GridMask` rasterises a region onto square cells. A cell is marked *mixed* when the region's
boundary may pass through it: the boundary is sampled every eighth of a cell, and every cell that the
square of half-size one-eighth cell around a sample overlaps is marked, so that no cell the boundary
touches is missed (and a boundary that is only approximated, such as a buffer's, stays covered while it
is within 6 cm of the true one). Every other cell lies wholly inside or wholly outside the region, and
the connected components of such cells get their label from one exact test each. Points in mixed cells
or outside the raster are answered by the exact predicate (shapely, prepared). The answer is therefore
always the exact one; the raster only decides how many points need the slow path.

:class:`MultiMask` stores several such rasters on one grid as one int8 code per cell, :class:`MaskBank`
queries the masks of many scenes at once; :class:`SegmentIndex` / :class:`SegmentBank` answer "within r of a
polyline" exactly from per-cell candidate lists.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import shapely
from scipy import ndimage

from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_LENGTH, EGO_REAR, EGO_WIDTH
from rtw_drive.scoring import kernels

#: Distance from the rear axle to the box centre, forward.
EGO_CENTER_OFFSET = (EGO_FRONT - EGO_REAR) / 2.0
EGO_HALF_LENGTH = EGO_LENGTH / 2.0
EGO_HALF_WIDTH = EGO_WIDTH / 2.0
#: Radius of the circle around the box centre that holds the whole ego box.
EGO_RADIUS = float(np.hypot(EGO_HALF_LENGTH, EGO_HALF_WIDTH))

MASK_OUT, MASK_IN, MASK_MIXED = 0, 1, 2
#: :func:`obb_intersect`'s tolerance (m): boxes this close count as touching.
OBB_EPS = 1e-9


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def interpolate_plan(poses: np.ndarray, start: np.ndarray, step: int = 5) -> np.ndarray:
    """Interpolate plans to 10 Hz.

    :param poses: (N, K, 3) world-frame poses at step, 2 step, ..., K step states after t = 0
    :param start: (N, 3) or (3,) pose at t = 0
    :param step: states between consecutive poses (5 for 0.5 s poses at 10 Hz)
    :return: (N, K * step + 1, 3) poses, heading wrapped to [-pi, pi)
    """
    return np.ascontiguousarray(interpolate_plan_fields(poses, start, step).transpose(2, 1, 0))


def interpolate_plan_fields(poses: np.ndarray, start: np.ndarray, step: int = 5) -> np.ndarray:
    """:func:`interpolate_plan` laid out field-major: (3, K * step + 1, N) x, y and heading rows (the layout the
    tracker reads; the same values)."""
    poses = np.asarray(poses, dtype=np.float64)
    n, k, _ = poses.shape
    start = np.broadcast_to(np.asarray(start, dtype=np.float64), (n, 3))
    knots = np.empty((3, k + 1, n))  # (3, K+1, N)
    knots[:, 0] = start.T
    knots[:, 1:] = poses.transpose(2, 1, 0)
    heading = knots[2]
    heading[1:] = heading[:1] + np.cumsum(wrap_angle(np.diff(heading, axis=0)), axis=0)
    frac = np.arange(step, dtype=np.float64) / step  # (step,)
    a, b = knots[:, :-1], knots[:, 1:]  # (3, K, N)
    out = np.empty((3, k * step + 1, n))
    inner = out[:, :-1].reshape(3, k, step, n)
    np.add(a[:, :, None, :], (b - a)[:, :, None, :] * frac[None, None, :, None], out=inner)  # (3, K, step, N)
    out[:, -1] = knots[:, -1]
    out[2] = wrap_angle(out[2])
    return out


def ego_box_centers(poses: np.ndarray) -> np.ndarray:
    """Box centres (..., 2) from rear-axle poses (..., >=3)."""
    h = poses[..., 2]
    return np.stack([poses[..., 0] + EGO_CENTER_OFFSET * np.cos(h), poses[..., 1] + EGO_CENTER_OFFSET * np.sin(h)], axis=-1)


def box_corners(
    cx: np.ndarray, cy: np.ndarray, heading: np.ndarray, half_length: np.ndarray | float, half_width: np.ndarray | float
) -> np.ndarray:
    """Corners (..., 4, 2) of oriented boxes: front-left, rear-left, rear-right, front-right."""
    c, s = np.cos(heading), np.sin(heading)
    return _corners(cx, cy, c, s, half_length, half_width)


def _corners(cx, cy, c, s, half_length, half_width) -> np.ndarray:
    lx, ly = half_length * c, half_length * s
    wx, wy = -half_width * s, half_width * c
    shape = np.broadcast_shapes(np.shape(cx), np.shape(lx), np.shape(wx))
    out = np.empty((*shape, 4, 2))
    fx, rx = cx + lx, cx - lx
    fy, ry = cy + ly, cy - ly
    out[..., 0, 0], out[..., 0, 1] = fx + wx, fy + wy
    out[..., 1, 0], out[..., 1, 1] = rx + wx, ry + wy
    out[..., 2, 0], out[..., 2, 1] = rx - wx, ry - wy
    out[..., 3, 0], out[..., 3, 1] = fx - wx, fy - wy
    return out


def ego_box(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Box centres (..., 2), footprint corners (..., 4, 2) and the heading's cosine and sine (...) of rear-axle
    poses (..., >=3), each trigonometric function evaluated once (the values of :func:`ego_box_centers` and
    :func:`ego_corners`)."""
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    cx = poses[..., 0] + EGO_CENTER_OFFSET * c
    cy = poses[..., 1] + EGO_CENTER_OFFSET * s
    return np.stack([cx, cy], axis=-1), _corners(cx, cy, c, s, EGO_HALF_LENGTH, EGO_HALF_WIDTH), c, s


def ego_corners(poses: np.ndarray) -> np.ndarray:
    """Ego footprint corners (..., 4, 2) from rear-axle poses (..., >=3)."""
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    cx = poses[..., 0] + EGO_CENTER_OFFSET * c
    cy = poses[..., 1] + EGO_CENTER_OFFSET * s
    return _corners(cx, cy, c, s, EGO_HALF_LENGTH, EGO_HALF_WIDTH)


def box_polygons(corners: np.ndarray) -> np.ndarray:
    """Shapely polygons from (..., 4, 2) corners (vectorised)."""
    return shapely.polygons(corners)


def obb_intersect(
    cx1: np.ndarray,
    cy1: np.ndarray,
    h1: np.ndarray,
    hl1: np.ndarray | float,
    hw1: np.ndarray | float,
    cx2: np.ndarray,
    cy2: np.ndarray,
    h2: np.ndarray,
    hl2: np.ndarray | float,
    hw2: np.ndarray | float,
) -> np.ndarray:
    """Separating-axis test for two oriented boxes (all arguments broadcast); touching counts as contact.

    A box of half-length 0 is a segment, so this also tests a segment (such as the ego's front edge)
    against a box.

    :return: bool array, True where the boxes overlap or touch
    """
    dx, dy = cx2 - cx1, cy2 - cy1
    c1, s1 = np.cos(h1), np.sin(h1)
    c2, s2 = np.cos(h2), np.sin(h2)
    cd = np.abs(c1 * c2 + s1 * s2)  # |cos(h2 - h1)|
    sd = np.abs(c1 * s2 - s1 * c2)  # |sin(h2 - h1)|
    eps = OBB_EPS
    ok = np.abs(dx * c1 + dy * s1) <= hl1 + hl2 * cd + hw2 * sd + eps
    ok &= np.abs(-dx * s1 + dy * c1) <= hw1 + hl2 * sd + hw2 * cd + eps
    ok &= np.abs(dx * c2 + dy * s2) <= hl2 + hl1 * cd + hw1 * sd + eps
    ok &= np.abs(-dx * s2 + dy * c2) <= hw2 + hl1 * sd + hw1 * cd + eps
    return ok


def relative_angle(ego_x: np.ndarray, ego_y: np.ndarray, ego_h: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Angle between the ego heading and the direction from the ego point to (px, py), in [0, pi].

    Computed as nuPlan's ``get_agent_relative_angle`` does, arccos of the dot product of the unit heading and
    the unit direction, so that the rare rounding past +-1 gives NaN there too (NaN compares as neither ahead
    nor behind), as does a point at the ego point itself.
    """
    dx, dy = px - ego_x, py - ego_y
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.sqrt(dx * dx + dy * dy)
        return np.arccos(np.cos(ego_h) * (dx / norm) + np.sin(ego_h) * (dy / norm))


# ---------------------------------------------------------------------------------------------- map polygons
def _offset_polyline(points: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Offset a polyline to its left by ``offset`` (per vertex), using the vertex bisector normals."""
    d = np.diff(points, axis=0)
    seg_len = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
    t = d / seg_len[:, None]
    tv = np.concatenate([t[:1], t[:-1] + t[1:], t[-1:]], axis=0)
    tv_len = np.maximum(np.hypot(tv[:, 0], tv[:, 1]), 1e-12)
    tv = tv / tv_len[:, None]
    normal = np.stack([-tv[:, 1], tv[:, 0]], axis=-1)
    # Miter correction: keep the offset distance from both adjacent segments (bounded for sharp corners).
    tin = np.concatenate([t[:1], t], axis=0)
    cos_half = np.clip(np.abs(np.sum(tv * tin, axis=1)), 0.5, 1.0)
    return points + normal * (offset / cos_half)[:, None]


def lane_polygon(lane) -> shapely.Geometry:
    """The lane's polygon: its left and right boundaries if given, else the centreline offset by half the
    (per-vertex) width to each side, with flat ends. Invalid rings are repaired with ``make_valid``."""
    if lane.left_boundary is not None and lane.right_boundary is not None:
        ring = np.concatenate([np.asarray(lane.left_boundary), np.asarray(lane.right_boundary)[::-1]], axis=0)
    else:
        center = np.asarray(lane.centerline, dtype=np.float64)
        half = np.asarray(lane.width, dtype=np.float64) / 2.0
        left = _offset_polyline(center, half)
        right = _offset_polyline(center, -half)
        ring = np.concatenate([left, right[::-1]], axis=0)
    poly = shapely.Polygon(ring)
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
        parts = [g for g in shapely.get_parts(poly) if g.geom_type in ("Polygon", "MultiPolygon")]
        poly = shapely.union_all(parts) if parts else shapely.Polygon()
    return poly


def area_polygon(area) -> shapely.Geometry:
    """Shapely polygon of a :class:`~rtw_drive.scenes.scene.DrivableArea` (holes kept, repaired if invalid)."""
    poly = shapely.Polygon(np.asarray(area.exterior), [np.asarray(h) for h in area.holes])
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    return poly


def drivable_union(scene) -> shapely.Geometry:
    """Union of all drivable polygons of a scene (road, intersection, car park)."""
    return shapely.union_all([area_polygon(a) for a in scene.drivable_areas])


# ---------------------------------------------------------------------------------------------- grid mask
def _boundary_segments(geom: shapely.Geometry) -> np.ndarray:
    """All boundary (or line) segments of a geometry as (M, 2, 2)."""
    lines = geom if geom.geom_type in ("LineString", "MultiLineString", "LinearRing") else geom.boundary
    segs = []
    for part in shapely.get_parts(lines):
        coords = shapely.get_coordinates(part)
        if len(coords) >= 2:
            segs.append(np.stack([coords[:-1], coords[1:]], axis=1))
    return np.concatenate(segs, axis=0) if segs else np.zeros((0, 2, 2))


class GridMask:
    """Exact, fast point-in-region queries for one region (see the module docstring).

    :param region: the region as a shapely (multi)polygon; its boundary decides which cells are mixed
    :param bounds: (xmin, ymin, xmax, ymax) of the raster; points outside it take the exact path
    :param cell: cell size (m)
    :param exact: exact predicate ``exact(x, y) -> bool array``; default: ``shapely.contains_xy(region, x, y)``
    :param boundary: geometry whose boundary stands for the region's (e.g. a buffered polygon for a
        distance predicate); default: the region
    :param max_cells: upper bound on the number of cells (the cell size grows to respect it)
    """

    def __init__(
        self,
        region: shapely.Geometry,
        bounds: tuple[float, float, float, float],
        cell: float = 1.0,
        exact: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
        boundary: shapely.Geometry | None = None,
        max_cells: int = 60_000,
    ) -> None:
        shapely.prepare(region)
        self.region = region
        #: the polygons a point must be strictly inside one of, where the exact predicate is that (polygons_mask)
        self.polygons: list | None = None
        self._exact = exact if exact is not None else (lambda x, y: shapely.contains_xy(region, x, y))
        xmin, ymin, xmax, ymax = bounds
        width, height = max(xmax - xmin, cell), max(ymax - ymin, cell)
        cell = max(cell, float(np.sqrt(width * height / max_cells)))
        self.cell = cell
        self.x0, self.y0 = xmin, ymin
        self.nx, self.ny = int(np.ceil(width / cell)), int(np.ceil(height / cell))
        self.labels = self._rasterise(boundary if boundary is not None else region)

    def _rasterise(self, boundary_geom: shapely.Geometry) -> np.ndarray:
        nx, ny, h = self.nx, self.ny, self.cell
        mixed = np.zeros((ny, nx), dtype=bool)
        segs = _boundary_segments(boundary_geom) if not boundary_geom.is_empty else np.zeros((0, 2, 2))
        if len(segs):
            a, b = segs[:, 0], segs[:, 1]
            n_samples = np.maximum(np.ceil(np.hypot(*(b - a).T) / (h / 8.0)).astype(np.int64), 1) + 1
            seg_id = np.repeat(np.arange(len(segs)), n_samples)
            start = np.cumsum(n_samples) - n_samples
            frac = (np.arange(n_samples.sum()) - start[seg_id]) / (n_samples[seg_id] - 1)
            pts = a[seg_id] + (b - a)[seg_id] * frac[:, None]
            r = h / 8.0
            for ox in (-r, r):
                for oy in (-r, r):
                    ix = np.floor((pts[:, 0] + ox - self.x0) / h).astype(np.int64)
                    iy = np.floor((pts[:, 1] + oy - self.y0) / h).astype(np.int64)
                    keep = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
                    mixed[iy[keep], ix[keep]] = True
        labels = np.full((ny, nx), MASK_MIXED, dtype=np.int8)
        comp, n_comp = ndimage.label(~mixed)
        if n_comp:
            flat = comp.ravel()
            order = np.argsort(flat, kind="stable")
            first = order[np.searchsorted(flat[order], np.arange(1, n_comp + 1))]
            iy, ix = np.divmod(first, nx)
            inside = np.asarray(self._exact(self.x0 + (ix + 0.5) * h, self.y0 + (iy + 0.5) * h), dtype=bool)
            comp_label = np.concatenate([[MASK_MIXED], np.where(inside, MASK_IN, MASK_OUT)]).astype(np.int8)
            labels = comp_label[comp]
        return labels.ravel()

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Raster labels (MASK_OUT, MASK_IN, MASK_MIXED) of the points; MASK_MIXED outside the raster."""
        ix = np.floor((x - self.x0) / self.cell).astype(np.int64)
        iy = np.floor((y - self.y0) / self.cell).astype(np.int64)
        inside = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        idx = np.where(inside, iy * self.nx + ix, 0)
        return np.where(inside, self.labels[idx], MASK_MIXED)

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Exact membership of the points (any shape)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        lab = self.lookup(x, y)
        out = lab == MASK_IN
        slow = lab == MASK_MIXED
        if slow.any():
            out[slow] = self._exact(x[slow], y[slow])
        return out


def polygons_mask(polygons: list[shapely.Geometry], bounds: tuple[float, float, float, float], cell: float = 1.0) -> GridMask:
    """A :class:`GridMask` for "strictly inside at least one of these polygons", each polygon tested on its own
    (NAVSIM's per-polygon ``contains``): a point on a polygon's boundary is outside it, also where two polygons
    share that boundary (the union would hold such a point). Every polygon's boundary marks mixed cells."""
    # largest first: a point is looked for in the likeliest polygon first (MaskBank.contains, _inside_any)
    polys = sorted((p for p in polygons if not p.is_empty), key=lambda p: -p.area)
    for p in polys:
        shapely.prepare(p)
    rings = [shapely.get_coordinates(r) for p in polys for part in shapely.get_parts(p) for r in shapely.get_rings(part)]
    boundary = shapely.MultiLineString([r for r in rings if len(r) >= 2]) if rings else shapely.MultiLineString()

    def exact(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        out = np.zeros(np.shape(x), dtype=bool)
        for p in polys:
            out |= shapely.contains_xy(p, x, y)
        return out

    region = shapely.union_all(polys) if polys else shapely.Polygon()
    mask = GridMask(region, bounds, cell=cell, exact=exact, boundary=boundary)
    mask.polygons = polys
    return mask


def ring_segments(polygons: list[shapely.Geometry]) -> tuple[np.ndarray, np.ndarray]:
    """Every edge of every ring (shells and holes of all parts) of each polygon: (S, 4) rows x1, y1, x2, y2 in ring
    order, and (P + 1,) the first row of each polygon (polygon ``p`` owns rows ``start[p]:start[p + 1]``)."""
    polys = np.asarray(list(polygons), dtype=object)
    if not len(polys):
        return np.zeros((0, 4)), np.zeros(1, dtype=np.int64)
    parts, part_of = shapely.get_parts(polys, return_index=True)
    rings, ring_of = shapely.get_rings(parts, return_index=True)
    coords, coord_ring = shapely.get_coordinates(rings, return_index=True)
    first = np.flatnonzero(coord_ring[1:] == coord_ring[:-1])  # consecutive vertices of one (closed) ring
    segs = np.ascontiguousarray(np.concatenate([coords[first], coords[first + 1]], axis=1))
    owner = part_of[ring_of[coord_ring[first]]]
    return segs, np.searchsorted(owner, np.arange(len(polys) + 1)).astype(np.int64)


#: Ring edges per horizontal band that :func:`edge_bands` aims at, and its most bands per polygon.
EDGES_PER_BAND = 8
MAX_BANDS = 1024


class EdgeBands(NamedTuple):
    """The ring edges of P polygons bucketed by horizontal bands, for the ray-crossing test: polygon ``p`` has
    ``n_p = first[p + 1] - first[p]`` bands, a point at height ``y`` falls in band
    ``b = clip(floor((y - y0[p]) * inv[p]), 0, n_p - 1)``, and rows ``ptr[first[p] + b]:ptr[first[p] + b + 1]`` of
    ``segs`` are, in ring order, the edges whose closed y-range meets that band. The band of a height is monotone in
    it, so every edge whose y-range holds ``y`` is listed in ``y``'s band: the only edges a ray from the point can
    cross or touch."""

    segs: np.ndarray  #: (B, 4) x1, y1, x2, y2; an edge is repeated in every band it meets
    y0: np.ndarray  #: (P,) the lowest y of each polygon's edges
    inv: np.ndarray  #: (P,) bands per metre (0 for a polygon of no height)
    first: np.ndarray  #: (P + 1,) each polygon's first band
    ptr: np.ndarray  #: (n_bands + 1,) each band's first row of ``segs``


def edge_bands(segs: np.ndarray, start: np.ndarray) -> EdgeBands:
    """:class:`EdgeBands` of :func:`ring_segments`' output: about :data:`EDGES_PER_BAND` edges a band, at most
    :data:`MAX_BANDS` bands a polygon."""
    segs = np.asarray(segs, dtype=np.float64).reshape(-1, 4)
    start = np.asarray(start, dtype=np.int64)
    n_edges = np.diff(start)
    owner = np.repeat(np.arange(len(n_edges)), n_edges)
    ylo, yhi = np.minimum(segs[:, 1], segs[:, 3]), np.maximum(segs[:, 1], segs[:, 3])
    y0, y1 = np.zeros(len(n_edges)), np.zeros(len(n_edges))
    has = n_edges > 0
    if has.any():
        y0[has] = np.minimum.reduceat(ylo, start[:-1][has])
        y1[has] = np.maximum.reduceat(yhi, start[:-1][has])
    n_bands = np.clip(n_edges // EDGES_PER_BAND, 1, MAX_BANDS)
    height = y1 - y0
    inv = np.where(height > 0.0, n_bands / np.where(height > 0.0, height, 1.0), 0.0)

    def band(y: np.ndarray) -> np.ndarray:  # the kernel's formula (inside_polygon)
        return np.clip(np.floor((y - y0[owner]) * inv[owner]), 0, n_bands[owner] - 1).astype(np.int64)

    lo = band(ylo)
    reps = band(yhi) - lo + 1
    edge = np.repeat(np.arange(len(segs)), reps)
    first = np.concatenate([[0], np.cumsum(n_bands)]).astype(np.int64)
    gband = first[owner[edge]] + lo[edge] + (np.arange(len(edge)) - np.repeat(np.cumsum(reps) - reps, reps))
    order = np.argsort(gband, kind="stable")  # by band, ring order within a band
    ptr = np.searchsorted(gband[order], np.arange(first[-1] + 1)).astype(np.int64)
    return EdgeBands(np.ascontiguousarray(segs[edge[order]]), y0, inv, first, ptr)


def concat_edge_bands(parts: list[EdgeBands]) -> EdgeBands:
    """Several :class:`EdgeBands` as one, the polygons in the order of ``parts``."""
    if not parts:
        return edge_bands(np.zeros((0, 4)), np.zeros(1, dtype=np.int64))
    rows = np.cumsum([0] + [len(b.segs) for b in parts])
    bands = np.cumsum([0] + [len(b.ptr) - 1 for b in parts])
    return EdgeBands(
        np.ascontiguousarray(np.concatenate([b.segs for b in parts])),
        np.concatenate([b.y0 for b in parts]),
        np.concatenate([b.inv for b in parts]),
        np.concatenate([*(b.first[:-1] + o for b, o in zip(parts, bands[:-1], strict=True)), bands[-1:]]).astype(np.int64),
        np.concatenate([*(b.ptr[:-1] + o for b, o in zip(parts, rows[:-1], strict=True)), rows[-1:]]).astype(np.int64),
    )


class SegmentIndex:
    """Exact "within ``radius`` of any of these polylines" queries, culled by a uniform grid of cells.

    Every polyline segment is cut into pieces no longer than a cell; each cell lists (compressed rows)
    the pieces whose bounding box, grown by ``radius``, overlaps it. A query computes the exact
    point-to-segment distance to the listed pieces only. Points outside the grid take the exact shapely
    path (``shapely.dwithin`` on the polylines).

    :param lines: polylines, each (K, 2) with K >= 2
    :param bounds: (xmin, ymin, xmax, ymax) of the grid
    :param radius: the distance threshold (m)
    :param cell: cell size (m); grows to respect ``max_cells``
    """

    def __init__(
        self,
        lines: list[np.ndarray],
        bounds: tuple[float, float, float, float],
        radius: float = 0.5,
        cell: float = 2.0,
        max_cells: int = 40_000,
    ) -> None:
        self.radius = float(radius)
        self.geometry = shapely.MultiLineString([np.asarray(c, dtype=np.float64) for c in lines])
        shapely.prepare(self.geometry)
        xmin, ymin, xmax, ymax = bounds
        width, height = max(xmax - xmin, cell), max(ymax - ymin, cell)
        cell = max(cell, float(np.sqrt(width * height / max_cells)))
        self.cell, self.x0, self.y0 = cell, xmin, ymin
        self.nx, self.ny = int(np.ceil(width / cell)), int(np.ceil(height / cell))
        segs = [np.stack([np.asarray(c)[:-1], np.asarray(c)[1:]], axis=1) for c in lines if len(c) >= 2]
        segs = np.concatenate(segs, axis=0) if segs else np.zeros((0, 2, 2))
        a, b = segs[:, 0], segs[:, 1]
        n_piece = np.maximum(np.ceil(np.hypot(*(b - a).T) / cell).astype(np.int64), 1)
        sid = np.repeat(np.arange(len(segs)), n_piece)
        k = np.arange(n_piece.sum()) - np.repeat(np.cumsum(n_piece) - n_piece, n_piece)
        f0, f1 = k / n_piece[sid], (k + 1) / n_piece[sid]
        self.p0 = a[sid] + (b - a)[sid] * f0[:, None]
        self.p1 = a[sid] + (b - a)[sid] * f1[:, None]
        lo = np.minimum(self.p0, self.p1) - radius
        hi = np.maximum(self.p0, self.p1) + radius
        ix0 = np.floor((lo[:, 0] - xmin) / cell).astype(np.int64)
        iy0 = np.floor((lo[:, 1] - ymin) / cell).astype(np.int64)
        ix1 = np.floor((hi[:, 0] - xmin) / cell).astype(np.int64)
        iy1 = np.floor((hi[:, 1] - ymin) / cell).astype(np.int64)
        cells, pieces = [], []
        span = int(np.max(np.maximum(ix1 - ix0, iy1 - iy0), initial=0)) + 1
        for dx in range(span):
            for dy in range(span):
                ix, iy = ix0 + dx, iy0 + dy
                ok = (ix <= ix1) & (iy <= iy1) & (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
                cells.append((iy * self.nx + ix)[ok])
                pieces.append(np.flatnonzero(ok))
        cells = np.concatenate(cells) if cells else np.zeros(0, dtype=np.int64)
        pieces = np.concatenate(pieces) if pieces else np.zeros(0, dtype=np.int64)
        order = np.argsort(cells, kind="stable")
        self.ids = pieces[order].astype(np.int32)
        # compressed rows over the non-empty cells only (sorted cell ids)
        self.keys, counts = np.unique(cells, return_counts=True)
        self.start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.counts = np.diff(self.start)  # pieces per non-empty cell (for SegmentBank)

    def exact(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The shapely path: ``dwithin`` of the points and the polylines."""
        return shapely.dwithin(self.geometry, shapely.points(x, y), self.radius)

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where the point is within ``radius`` of a polyline (exact)."""
        shape = np.shape(x)
        x, y = np.ravel(np.asarray(x, dtype=np.float64)), np.ravel(np.asarray(y, dtype=np.float64))
        ix = np.floor((x - self.x0) / self.cell).astype(np.int64)
        iy = np.floor((y - self.y0) / self.cell).astype(np.int64)
        in_grid = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        out = np.zeros(len(x), dtype=bool)
        if len(self.keys):
            cell = np.where(in_grid, iy * self.nx + ix, -1)
            pos = np.minimum(np.searchsorted(self.keys, cell), len(self.keys) - 1)
            found = in_grid & (self.keys[pos] == cell)
            lo = self.start[pos]
            cnt = np.where(found, self.start[pos + 1] - lo, 0)
            total = int(cnt.sum())
            if total:
                q = np.repeat(np.arange(len(x)), cnt)
                k = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
                piece = self.ids[lo[q] + k]
                d2 = _point_segment_dist2(x[q], y[q], self.p0[piece], self.p1[piece])
                out[q[d2 <= self.radius**2]] = True
        slow = ~in_grid
        if slow.any():
            out[slow] = self.exact(x[slow], y[slow])
        return out.reshape(shape)


def _point_segment_dist2(px: np.ndarray, py: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    abx, aby = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    apx, apy = px - a[:, 0], py - a[:, 1]
    den = abx * abx + aby * aby
    t = np.clip((apx * abx + apy * aby) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    dx, dy = apx - t * abx, apy - t * aby
    return dx * dx + dy * dy


class SegmentBank:
    """Several :class:`SegmentIndex` (one per scene) queried in one vectorised call."""

    def __init__(self, indices: list[SegmentIndex]) -> None:
        self.indices = indices
        n_cells = np.array([ix.nx * ix.ny for ix in indices], dtype=np.int64)
        n_pieces = np.array([len(ix.p0) for ix in indices], dtype=np.int64)
        self.cell_offset = np.concatenate([[0], np.cumsum(n_cells)[:-1]])
        self.piece_offset = np.concatenate([[0], np.cumsum(n_pieces)[:-1]])
        id_offset = np.concatenate([[0], np.cumsum([len(ix.ids) for ix in indices])[:-1]])
        # global sorted keys of the non-empty cells, and their rows in the concatenated piece lists
        self.keys = np.concatenate([ix.keys + o for ix, o in zip(indices, self.cell_offset, strict=True)])
        # scene i's keys are keys[key_start[i]:key_start[i + 1]] (the compiled test searches only those)
        self.key_start = np.concatenate([[0], np.cumsum([len(ix.keys) for ix in indices])]).astype(np.int64)
        self.lo = np.concatenate([ix.start[:-1] + o for ix, o in zip(indices, id_offset, strict=True)])
        self.count = np.concatenate([ix.counts for ix in indices])
        self.ids = np.concatenate([ix.ids for ix in indices])
        self.p0 = np.concatenate([ix.p0 for ix in indices])
        self.p1 = np.concatenate([ix.p1 for ix in indices])
        self.x0 = np.array([ix.x0 for ix in indices])
        self.y0 = np.array([ix.y0 for ix in indices])
        self.cell = np.array([ix.cell for ix in indices])
        self.nx = np.array([ix.nx for ix in indices])
        self.ny = np.array([ix.ny for ix in indices])
        self.r2 = np.array([ix.radius**2 for ix in indices])

    def contains(self, idx: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``idx`` (index of the scene's SegmentIndex), x, y of the same shape -> bool of that shape."""
        shape = np.shape(x)
        idx, x, y = np.ravel(idx), np.ravel(np.asarray(x, dtype=np.float64)), np.ravel(np.asarray(y, dtype=np.float64))
        if kernels.backend() == "numba":
            state = np.empty(len(x), dtype=np.int8)
            _segment_kernel(idx.astype(np.int64), x, y, self.tables(), state)
            out = state == 1
            slow = np.flatnonzero(state < 0)
            if len(slow):
                out[slow] = self._outside_grid(idx[slow], x[slow], y[slow])
            return out.reshape(shape)
        ix = np.floor((x - self.x0[idx]) / self.cell[idx]).astype(np.int64)
        iy = np.floor((y - self.y0[idx]) / self.cell[idx]).astype(np.int64)
        in_grid = (ix >= 0) & (ix < self.nx[idx]) & (iy >= 0) & (iy < self.ny[idx])
        cell = np.where(in_grid, self.cell_offset[idx] + iy * self.nx[idx] + ix, -1)
        pos = np.minimum(np.searchsorted(self.keys, cell), max(len(self.keys) - 1, 0))
        found = in_grid & (self.keys[pos] == cell) if len(self.keys) else np.zeros(len(x), dtype=bool)
        lo = self.lo[pos] if len(self.keys) else np.zeros(len(x), dtype=np.int64)
        cnt = np.where(found, self.count[pos], 0) if len(self.keys) else np.zeros(len(x), dtype=np.int64)
        out = np.zeros(len(x), dtype=bool)
        total = int(cnt.sum())
        if total:
            q = np.repeat(np.arange(len(x)), cnt)
            k = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            piece = self.ids[lo[q] + k] + self.piece_offset[idx[q]]
            d2 = _point_segment_dist2(x[q], y[q], self.p0[piece], self.p1[piece])
            out[q[d2 <= self.r2[idx[q]]]] = True
        slow = np.flatnonzero(~in_grid)
        if len(slow):
            out[slow] = self._outside_grid(idx[slow], x[slow], y[slow])
        return out.reshape(shape)

    def tables(self) -> tuple:
        """The arrays the compiled test reads (:func:`segment_point`), in its order."""
        return (self.x0, self.y0, self.cell, self.nx, self.ny, self.cell_offset, self.keys, self.key_start, self.lo,
                self.count, self.ids, self.piece_offset, self.p0, self.p1, self.r2)  # fmt: skip

    def _outside_grid(self, idx: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The shapely path for points outside their scene's grid (``dwithin`` of the polylines)."""
        geoms = np.array([ix.geometry for ix in self.indices], dtype=object)[idx]
        return shapely.dwithin(geoms, shapely.points(x, y), np.sqrt(self.r2[idx]))


class MultiMask:
    """Several :class:`GridMask` on the same raster, stored as one uint8 code per cell (base-3 digits)."""

    def __init__(self, masks: list[GridMask]) -> None:
        first = masks[0]
        for m in masks[1:]:
            if (m.x0, m.y0, m.cell, m.nx, m.ny) != (first.x0, first.y0, first.cell, first.nx, first.ny):
                raise ValueError("MultiMask: all masks must share one raster")
        if len(masks) > 5:
            raise ValueError("MultiMask: at most 5 masks fit in a uint8 code")
        # only the exact predicates are kept, so that the per-mask rasters are freed once combined
        self.exact = [m._exact for m in masks]
        self.regions = [m.region for m in masks]
        self.polygons = [m.polygons for m in masks]  # per mask: its polygons (polygons_mask) or None
        self.x0, self.y0, self.cell, self.nx, self.ny = first.x0, first.y0, first.cell, first.nx, first.ny
        self.labels = sum(m.labels.astype(np.int16) * 3**j for j, m in enumerate(masks)).astype(np.uint8)
        self.outside_code = sum(MASK_MIXED * 3**j for j in range(len(masks)))
        self._bands: dict[int, EdgeBands] = {}

    def bands(self, which: int) -> EdgeBands:
        """:func:`edge_bands` of predicate ``which``'s polygons (built on first use; it must have polygons)."""
        hit = self._bands.get(which)
        if hit is None:
            hit = self._bands[which] = edge_bands(*ring_segments(self.polygons[which]))
        return hit

    def with_mask(self, which: int, mask: GridMask) -> MultiMask:
        """A copy with predicate ``which`` replaced by ``mask`` (on the same raster); the others are shared."""
        if (mask.x0, mask.y0, mask.cell, mask.nx, mask.ny) != (self.x0, self.y0, self.cell, self.nx, self.ny):
            raise ValueError("MultiMask.with_mask: the mask must share the raster")
        if not 0 <= which < len(self.exact):
            raise ValueError(f"which must be in [0, {len(self.exact)}), got {which}")
        out = object.__new__(MultiMask)
        out.__dict__.update(self.__dict__)
        out.exact, out.regions, out.polygons = list(self.exact), list(self.regions), list(self.polygons)
        out.exact[which], out.regions[which], out.polygons[which] = mask._exact, mask.region, mask.polygons
        out._bands = {k: v for k, v in self._bands.items() if k != which}
        digit = 3**which
        labels = self.labels.astype(np.int16)
        out.labels = (labels - (labels // digit) % 3 * digit + mask.labels.astype(np.int16) * digit).astype(np.uint8)
        return out


#: Base-3 digit ``which`` of every uint8 code, as a lookup table per digit (one gather instead of two integer
#: divisions per point).
CODE_DIGITS = (np.arange(256)[None, :] // 3 ** np.arange(5)[:, None] % 3).astype(np.uint8)


def code_digit(codes: np.ndarray, which: int) -> np.ndarray:
    """Label (:data:`MASK_OUT`, :data:`MASK_IN` or :data:`MASK_MIXED`) of mask ``which`` in :class:`MultiMask`
    codes: ``(codes // 3**which) % 3``."""
    return CODE_DIGITS[which][codes]


class MaskBank:
    """Several :class:`MultiMask` (one per scene) queried in one vectorised call."""

    def __init__(self, masks: list[MultiMask]) -> None:
        self.masks = masks
        sizes = np.array([m.labels.size for m in masks], dtype=np.int64)
        self.offset = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self.labels = np.concatenate([m.labels for m in masks])
        self.x0 = np.array([m.x0 for m in masks])
        self.y0 = np.array([m.y0 for m in masks])
        self.cell = np.array([m.cell for m in masks])
        self.inv_cell = 1.0 / self.cell
        self.nx = np.array([m.nx for m in masks])
        self.ny = np.array([m.ny for m in masks])
        self.outside_code = masks[0].outside_code if masks else 0
        self._polygon_tables: dict[int, tuple | None] = {}

    def _polygon_table(self, which: int) -> tuple | None:
        """Predicate ``which`` of every scene as one flat array of prepared polygons, their bounds and each scene's
        offset and count; None when a scene's predicate is not "strictly inside one of these polygons"."""
        if which not in self._polygon_tables:
            lists = [getattr(m, "polygons", None) for m in self.masks]
            lists = [None if p is None else p[which] for p in lists]
            if any(p is None for p in lists):
                self._polygon_tables[which] = None
            else:
                count = np.array([len(p) for p in lists], dtype=np.int64)
                polys = np.array([g for p in lists for g in p], dtype=object)
                bounds = shapely.bounds(polys) if len(polys) else np.zeros((0, 4))
                offset = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
                # the ring edges by band, for the compiled point-in-polygon test (kept per scene's MultiMask)
                bands = concat_edge_bands([m.bands(which) for m in self.masks])
                self._polygon_tables[which] = (polys, np.ascontiguousarray(bounds), offset, count, bands)
        return self._polygon_tables[which]

    def codes(self, idx: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Raster codes of the points; ``idx`` broadcasts against x and y (e.g. (N, 1) for (N, T) points),
        so that the per-scene raster parameters are gathered once per row. The all-mixed code outside a
        scene's raster."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        idx = np.asarray(idx)
        if kernels.backend() == "numba" and _rows_form(idx, x, y):
            # one scene per leading row (the scorer's case): the compiled lookup, the same arithmetic
            rows = idx.reshape(-1).astype(np.int64)
            out = np.empty(x.shape, dtype=self.labels.dtype)
            _codes_kernel(rows, np.ascontiguousarray(x).reshape(len(rows), -1), np.ascontiguousarray(y).reshape(len(rows), -1),
                          self.x0, self.y0, self.inv_cell, self.nx, self.ny, self.offset, self.labels,
                          self.outside_code, out.reshape(len(rows), -1))  # fmt: skip
            return out
        inv = self.inv_cell[idx]
        fx = (x - self.x0[idx]) * inv
        fy = (y - self.y0[idx]) * inv
        nx = self.nx[idx]
        in_grid = (fx >= 0.0) & (fx < nx) & (fy >= 0.0) & (fy < self.ny[idx])
        flat = self.offset[idx] + fy.astype(np.int64) * nx + fx.astype(np.int64)  # truncation = floor here
        return np.where(in_grid, self.labels[np.where(in_grid, flat, 0)], self.outside_code)

    def contains(self, idx: np.ndarray, x: np.ndarray, y: np.ndarray, which: int = 0, codes: np.ndarray | None = None):
        """Exact membership in predicate ``which`` of each scene's MultiMask; ``idx`` broadcasts against x, y."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        shape = np.broadcast_shapes(np.shape(x), np.shape(idx))
        codes = self.codes(idx, x, y) if codes is None else codes
        if kernels.backend() == "numba" and _rows_form(idx, x, y, codes):
            table = self._polygon_table(which)
            if table is not None:
                return _contains_compiled(table, which, idx, x, y, codes)
        lab = code_digit(np.ravel(np.broadcast_to(codes, shape)), which)
        out = lab == MASK_IN
        slow = np.flatnonzero(lab == MASK_MIXED)
        if len(slow):
            sidx = np.ravel(np.broadcast_to(idx, shape))[slow]
            xs = np.ravel(np.broadcast_to(x, shape))[slow]
            ys = np.ravel(np.broadcast_to(y, shape))[slow]
            table = self._polygon_table(which)
            if table is not None:
                out[slow] = _inside_any(table, sidx, xs, ys)
                return out.reshape(shape)
            order = np.argsort(sidx, kind="stable")
            bounds = np.flatnonzero(np.diff(sidx[order])) + 1
            for grp in np.split(order, bounds):
                m = sidx[grp[0]]
                out[slow[grp]] = self.masks[m].exact[which](xs[grp], ys[grp])
        return out.reshape(shape)


def _rows_form(idx: np.ndarray, x: np.ndarray, *like: np.ndarray) -> bool:
    """Whether the points are (R, ...) with one scene per leading row (``idx`` (R, 1, ...)): the compiled paths'
    layout, the scorer's case."""
    idx = np.asarray(idx)
    return bool(x.size and all(a.shape == x.shape for a in like) and idx.ndim == x.ndim and idx.shape[0] == x.shape[0]
                and all(d == 1 for d in idx.shape[1:]))  # fmt: skip


def _contains_compiled(table: tuple, which: int, idx: np.ndarray, x: np.ndarray, y: np.ndarray, codes: np.ndarray):
    """:meth:`MaskBank.contains` in one compiled pass (digit lookup, then the crossing test of the mixed cells'
    points); shapely answers only the points within rounding of a boundary."""
    rows = np.asarray(idx).reshape(-1).astype(np.int64)
    n = len(rows)
    state = np.empty(x.shape, dtype=np.int8)
    _contains_kernel(rows, np.ascontiguousarray(x).reshape(n, -1), np.ascontiguousarray(y).reshape(n, -1),
                     np.ascontiguousarray(codes).reshape(n, -1), CODE_DIGITS[which], table[2], table[3], table[1],
                     table[4], state.reshape(n, -1))  # fmt: skip
    out = state == 1
    left = np.flatnonzero(state < 0)
    if len(left):
        flat = out.reshape(-1)
        sidx = np.repeat(rows, x.size // max(n, 1))[left]
        flat[left] = _inside_any((*table[:4], None), sidx, x.reshape(-1)[left], y.reshape(-1)[left])
    return out


def _inside_any(table: tuple, sidx: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Whether each point is strictly inside at least one polygon of its scene (``table`` from
    :meth:`MaskBank._polygon_table`): the polygons whose bounds hold the point, tested in one vectorised call."""
    polys, bounds, offset, count, bands = table
    if bands is not None and kernels.backend() == "numba":
        # the compiled crossing test; it leaves to shapely only the points it cannot decide exactly (on or within
        # rounding of a polygon's boundary)
        state = np.empty(len(sidx), dtype=np.int8)
        _inside_kernel(sidx.astype(np.int64), x, y, offset, count, bounds, bands, state)
        out = state == 1
        left = np.flatnonzero(state < 0)
        if len(left):
            out[left] = _inside_any((*table[:4], None), sidx[left], x[left], y[left])
        return out
    cnt = count[sidx]
    q = np.repeat(np.arange(len(sidx)), cnt)
    pid = offset[sidx][q] + np.arange(len(q)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    b, px, py = bounds[pid], x[q], y[q]
    near = (px >= b[:, 0]) & (px <= b[:, 2]) & (py >= b[:, 1]) & (py <= b[:, 3])
    q, pid = q[near], pid[near]
    out = np.zeros(len(sidx), dtype=bool)
    if len(q):
        # each point's first candidate (its scene's polygons come largest first), then the others of the points
        # not inside it
        first = np.ones(len(q), dtype=bool)
        first[1:] = q[1:] != q[:-1]
        qf = q[first]
        out[qf[shapely.contains_xy(polys[pid[first]], x[qf], y[qf])]] = True
        rest = ~first & ~out[q]
        q, pid = q[rest], pid[rest]
        if len(q):
            out[q[shapely.contains_xy(polys[pid], x[q], y[q])]] = True
    return out


@kernels.jit
def _codes_kernel(rows, x, y, x0, y0, inv, nx, ny, offset, labels, outside, out):  # pragma: no cover - compiled
    """:meth:`MaskBank.codes` for (R, K) points, row r in scene ``rows[r]``: the same operations point by point."""
    for r in range(x.shape[0]):
        s = rows[r]
        sx0, sy0, sinv, snx, sny, soff = x0[s], y0[s], inv[s], nx[s], ny[s], offset[s]
        for k in range(x.shape[1]):
            fx = (x[r, k] - sx0) * sinv
            fy = (y[r, k] - sy0) * sinv
            if fx >= 0.0 and fx < snx and fy >= 0.0 and fy < sny:
                out[r, k] = labels[soff + int(fy) * snx + int(fx)]
            else:
                out[r, k] = outside


#: Relative error bound of the float64 orientation determinant (GEOS's and Shewchuk's filters use 1e-15 and
#: 3.3e-16): a determinant this close to 0 has no sure sign.
_ORIENTATION_EPS = 1e-15


@kernels.jit
def _crossing_parity(px, py, segs, lo, hi):  # pragma: no cover - compiled
    """1 if (px, py) is strictly inside the polygon whose ring edges meeting height ``py`` are among ``segs[lo:hi]``
    (its :class:`EdgeBands` band), 0 if strictly outside, -1 if it lies on the boundary or within rounding of it
    (the caller asks shapely). A ray towards +x crosses the upward-half-open edges, as GEOS's
    ``RayCrossingCounter`` counts them; each orientation is used only where its float64 sign is certain, so every
    answer given is exact. An edge whose y-range misses ``py`` changes nothing, so the band's edges suffice."""
    crossings = 0
    for e in range(lo, hi):
        x1, y1, x2, y2 = segs[e, 0], segs[e, 1], segs[e, 2], segs[e, 3]
        if x1 < px and x2 < px:
            continue
        if px == x2 and py == y2:
            return -1
        if y1 == py and y2 == py:
            if min(x1, x2) <= px <= max(x1, x2):
                return -1
            continue
        if (y1 > py and y2 <= py) or (y2 > py and y1 <= py):
            left = (x1 - px) * (y2 - py)
            right = (y1 - py) * (x2 - px)
            det = left - right
            if abs(det) <= _ORIENTATION_EPS * (abs(left) + abs(right)):
                return -1
            if (det > 0.0) == (y2 > y1):
                crossings += 1
    return crossings & 1


@kernels.jit
def _inside_kernel(sidx, x, y, offset, count, bounds, bands, out):  # pragma: no cover - compiled
    """:func:`_inside_any` point by point: 1 strictly inside one of its scene's polygons, 0 inside none, -1 where a
    polygon could not decide and none decided inside."""
    for q in range(len(x)):
        out[q] = _inside_point(x[q], y[q], sidx[q], offset, count, bounds, bands)


@kernels.jit
def inside_polygon(px, py, pid, bounds, bands):  # pragma: no cover - compiled
    """Polygon ``pid`` of ``bands`` (:class:`EdgeBands`, ``bounds`` (P, 4) its polygons' bounds): 1 if (px, py) is
    strictly inside, 0 if not, -1 if it is on or within rounding of its boundary (shapely must say)."""
    if not (bounds[pid, 0] <= px <= bounds[pid, 2] and bounds[pid, 1] <= py <= bounds[pid, 3]):
        return 0
    segs, y0, inv, first, ptr = bands
    b = min(max(np.floor((py - y0[pid]) * inv[pid]), 0.0), first[pid + 1] - first[pid] - 1)  # edge_bands' band
    g = first[pid] + int(b)
    return _crossing_parity(px, py, segs, ptr[g], ptr[g + 1])


@kernels.jit
def _inside_point(px, py, s, offset, count, bounds, bands):  # pragma: no cover - compiled
    """One point of :func:`_inside_kernel`; ``bands``: the polygons' :class:`EdgeBands`."""
    res = 0
    for pid in range(offset[s], offset[s] + count[s]):
        r = inside_polygon(px, py, pid, bounds, bands)
        if r == 1:
            return 1
        if r < 0:
            res = -1
    return res


@kernels.jit
def _contains_kernel(rows, x, y, codes, digit, offset, count, bounds, bands, out):  # pragma: no cover
    """:func:`_contains_compiled` for (R, K) points, row r in scene ``rows[r]``: 1 inside, 0 outside, -1 undecided."""
    for r in range(x.shape[0]):
        s = rows[r]
        for k in range(x.shape[1]):
            lab = digit[codes[r, k]]
            if lab == MASK_IN:
                out[r, k] = 1
            elif lab == MASK_OUT:
                out[r, k] = 0
            else:
                out[r, k] = _inside_point(x[r, k], y[r, k], s, offset, count, bounds, bands)


@kernels.jit
def _segment_kernel(idx, x, y, tables, out):  # pragma: no cover - compiled
    """:meth:`SegmentBank.contains` point by point (:func:`segment_point`)."""
    for q in range(len(x)):
        out[q] = segment_point(idx[q], x[q], y[q], tables)


@kernels.jit
def segment_point(s, px, py, tables):  # pragma: no cover - compiled
    """One point of :meth:`SegmentBank.contains` in scene ``s`` (``tables``: :meth:`SegmentBank.tables`), the same
    arithmetic (:func:`_point_segment_dist2`'s): 1 within the radius of a listed piece, 0 not, -1 outside the scene's
    grid (the caller asks shapely)."""
    x0, y0, cell, nx, ny, cell_offset, keys, key_start, lo, count, ids, piece_offset, p0, p1, r2 = tables
    fx = np.floor((px - x0[s]) / cell[s])
    fy = np.floor((py - y0[s]) / cell[s])
    if not (fx >= 0 and fx < nx[s] and fy >= 0 and fy < ny[s]):
        return -1
    c = cell_offset[s] + int(fy) * nx[s] + int(fx)
    first, end = key_start[s], key_start[s + 1]
    pos = first + np.searchsorted(keys[first:end], c)  # the scene's own keys: a short, cache-local search
    if pos >= end or keys[pos] != c:
        return 0
    for m in range(count[pos]):
        piece = ids[lo[pos] + m] + piece_offset[s]
        ax, ay = p0[piece, 0], p0[piece, 1]
        abx, aby = p1[piece, 0] - ax, p1[piece, 1] - ay
        apx, apy = px - ax, py - ay
        den = abx * abx + aby * aby
        t = (apx * abx + apy * aby) / (den if den > 0 else 1.0)
        t = min(max(t, 0.0), 1.0)
        dx, dy = apx - t * abx, apy - t * aby
        if dx * dx + dy * dy <= r2[s]:
            return 1
    return 0
