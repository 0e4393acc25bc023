"""Road and intersection geometry for the scene generator.

Plain numpy: polylines with arc length, multi-lane straight / curved roads, signalised 4-way
intersections with lane connectors, and on-ramp merges. Every builder returns a :class:`RoadMap`
holding :class:`~rtw_drive.scenes.scene.Lane` objects, typed drivable polygons and, per lane id, a
:class:`Polyline` for fast arc-length interpolation and projection.

Conventions: right-hand traffic; a lane's centreline runs in its driving direction; lateral offsets
``d`` are positive to the left of the driving direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rtw_drive.scenes.scene import DrivableArea, Lane

try:  # np.interp without its Python wrapper (which only adds a complex-input check): real inputs only
    from numpy._core.multiarray import interp as _interp
except ImportError:  # pragma: no cover - other numpy layouts
    _interp = np.interp
_amin, _amax = np.minimum.reduce, np.maximum.reduce  # ndarray.min / max without their Python wrappers

__all__ = [
    "Polyline",
    "RoadMap",
    "arc_polyline",
    "build_intersection",
    "build_merge",
    "build_road",
    "hermite_connector",
]


class Polyline:
    """A 2-D polyline with arc length, vertex headings and curvature.

    Positions are interpolated linearly in arc length, headings linearly between vertex headings
    (the mean of the adjacent segment directions), so that densely sampled curves give smooth
    headings. Queries beyond either end extrapolate along the end tangent.

    :param xy: (N, 2) vertices, N >= 2, consecutive vertices distinct
    """

    __slots__ = ("_curvature", "_lohi", "_normals", "_seg_dir", "_seg_len", "heading", "length", "s", "xy")

    def __init__(self, xy: np.ndarray) -> None:
        xy = np.asarray(xy, dtype=np.float64)
        self._lohi = self._normals = None
        if len(xy) == 2:  # a straight segment: the common case, in scalar arithmetic
            (x0, y0), (x1, y1) = xy.tolist()
            dx, dy = x1 - x0, y1 - y0
            seg0 = math.sqrt(dx * dx + dy * dy)
            self.xy = xy
            self._seg_len = np.array([seg0])
            self._seg_dir = np.array([[dx / seg0, dy / seg0]])
            self.s = np.array([0.0, seg0])
            self.length = seg0
            h0 = float(np.arctan2(dy, dx))
            self.heading = np.array([h0, h0])
            self._curvature = None  # zeros, computed on first use
            return
        d = xy[1:] - xy[:-1]
        dx, dy = d[:, 0], d[:, 1]
        seg = np.sqrt(dx * dx + dy * dy)
        if len(seg) > 1 and _amin(seg) <= 1e-9:
            keep = np.concatenate(([True], seg > 1e-9))
            xy = xy[keep]
            d = xy[1:] - xy[:-1]
            dx, dy = d[:, 0], d[:, 1]
            seg = np.sqrt(dx * dx + dy * dy)
        self.xy = xy
        self._seg_len = seg
        self._seg_dir = d / seg[:, None]
        if len(seg) == 1:  # a straight segment: the common case, kept cheap
            self.s = np.array([0.0, seg[0]])
            self.length = float(seg[0])
            h0 = float(np.arctan2(d[0, 1], d[0, 0]))
            self.heading = np.array([h0, h0])
            self._curvature = None  # zeros, computed on first use
            return
        n = len(xy)
        s = np.empty(n)
        s[0] = 0.0
        np.cumsum(seg, out=s[1:])
        self.s = s
        self.length = float(s[-1])
        raw = np.arctan2(dy, dx)
        dh = raw[1:] - raw[:-1]
        dh += np.pi
        dh %= 2 * np.pi
        dh -= np.pi
        # segment headings unwrapped: raw[0] followed by raw[0] + cumsum(dh)
        seg_h = np.empty(n - 1)
        seg_h[0] = raw[0]
        np.cumsum(dh, out=seg_h[1:])
        seg_h[1:] += raw[0]
        h = np.empty(n)
        h[0], h[-1] = seg_h[0], seg_h[-1]
        np.add(seg_h[:-1], seg_h[1:], out=h[1:-1])
        h[1:-1] *= 0.5
        self.heading = h
        self._curvature = None  # computed on first use (most polylines never need it)

    @property
    def curvature(self) -> np.ndarray:
        """(N,) curvature at the vertices (1/m, left positive)."""
        k = self._curvature
        if k is None:
            h, s = self.heading, self.s
            k = np.empty(len(h))
            k[1:-1] = (h[2:] - h[:-2]) / (s[2:] - s[:-2])
            k[0] = (h[1] - h[0]) / (s[1] - s[0])
            k[-1] = (h[-1] - h[-2]) / (s[-1] - s[-2])
            self._curvature = k
        return k

    def interp(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position and heading at arc lengths ``s`` (any shape)."""
        s = np.asarray(s, dtype=np.float64)
        ps, xy = self.s, self.xy
        x = _interp(s, ps, xy[:, 0])
        y = _interp(s, ps, xy[:, 1])
        h = _interp(s, ps, self.heading)
        if s.size and (_amin(s, axis=None) < 0.0 or _amax(s, axis=None) > self.length):
            over = s - np.minimum(np.maximum(s, 0.0), self.length)
            hh = np.where(over > 0, self.heading[-1], self.heading[0])
            x = x + over * np.cos(hh)
            y = y + over * np.sin(hh)
        return x, y, h

    def interp_offset(self, s: np.ndarray, d: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position and path heading at arc length ``s`` and lateral offset ``d`` (left positive)."""
        x, y, h = self.interp(s)
        return x - np.sin(h) * d, y + np.cos(h) * d, h

    def curvature_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.s, self.curvature)

    def project(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project (P, 2) points: arc length ``s``, signed lateral offset ``d`` and path heading there.

        Points beyond the ends project onto the extended end segments (s < 0 or s > length).
        """
        pts = np.asarray(pts, dtype=np.float64)
        u = self._seg_dir
        if len(u) == 1:
            # one segment, extended at both ends: no clipping and no nearest-segment search
            rx, ry = pts[:, 0] - self.xy[0, 0], pts[:, 1] - self.xy[0, 1]
            ux, uy = u[0, 0], u[0, 1]
            s = (rx * ux + ry * uy) + 0.0
            d = -(rx * uy - ry * ux)
            return s, d, np.full(len(pts), self.heading[0])
        a = self.xy[:-1]
        rx = np.subtract.outer(pts[:, 0], a[:, 0])
        ry = np.subtract.outer(pts[:, 1], a[:, 1])
        ux, uy = u[:, 0], u[:, 1]
        # in place where possible: these (points, segments) arrays are the cost of a projection
        t = rx * ux
        t += ry * uy
        cross = rx * uy
        ry *= ux
        cross -= ry
        lo, hi = self._bounds()
        tc = np.maximum(t, lo)
        np.minimum(tc, hi, out=tc)
        e = np.subtract(t, tc, out=t)
        e *= e
        rx = np.multiply(cross, cross, out=rx)
        e += rx
        m = np.argmin(e, axis=1)
        idx = np.arange(len(pts))
        s = self.s[m] + tc[idx, m]
        d = -cross[idx, m]
        h = _interp(np.minimum(np.maximum(s, 0.0), self.length), self.s, self.heading)
        return s, d, h

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Clipping bounds of the projection on each segment (the end segments extend to infinity)."""
        if self._lohi is None:
            lo = np.zeros(len(self._seg_len))
            hi = self._seg_len.copy()
            lo[0] = -np.inf
            hi[-1] = np.inf
            self._lohi = (lo, hi)
        return self._lohi

    def window(self, s_from: float, s_to: float) -> tuple[Polyline, float]:
        """The sub-polyline of the vertices spanning [s_from, s_to] and the arc length of its start."""
        if len(self.xy) == 2:
            return self, 0.0
        i0 = max(int(np.searchsorted(self.s, s_from)) - 1, 0)
        i1 = min(int(np.searchsorted(self.s, s_to)) + 1, len(self.xy))
        if i1 - i0 < 2:
            i0, i1 = max(i1 - 2, 0), max(i1, 2)
        if i0 == 0 and i1 == len(self.xy):
            return self, 0.0
        return Polyline(self.xy[i0:i1]), float(self.s[i0])

    def offset(self, d: float | np.ndarray) -> np.ndarray:
        """Vertices shifted by ``d`` to the left along the vertex normals, (N, 2)."""
        n = self._normals
        if n is None:
            n = self._normals = np.stack([-np.sin(self.heading), np.cos(self.heading)], axis=1)
        return self.xy + n * np.asarray(d, dtype=np.float64).reshape(-1, 1)


def _gradient(f: np.ndarray, spacing: float | np.ndarray = 1.0) -> np.ndarray:
    """``np.gradient(f, spacing)`` of a 1-D array (edge order 1), the same arithmetic without its overhead.

    :param f: (N,) values, N >= 2
    :param spacing: a scalar step or the (N,) sample coordinates
    """
    f = np.asarray(f, dtype=np.float64)
    out = np.empty_like(f)
    if np.ndim(spacing) == 0:
        dx = float(spacing)
    else:
        dx = np.diff(spacing)
        if (dx == dx[0]).all():
            dx = dx[0]
    if np.ndim(dx) == 0:
        out[1:-1] = (f[2:] - f[:-2]) / (2.0 * dx)
        out[0] = (f[1] - f[0]) / dx
        out[-1] = (f[-1] - f[-2]) / dx
        return out
    dx1, dx2 = dx[:-1], dx[1:]
    a = -(dx2) / (dx1 * (dx1 + dx2))
    b = (dx2 - dx1) / (dx1 * dx2)
    c = dx1 / (dx2 * (dx1 + dx2))
    out[1:-1] = a * f[:-2] + b * f[1:-1] + c * f[2:]
    out[0] = (f[1] - f[0]) / dx[0]
    out[-1] = (f[-1] - f[-2]) / dx[-1]
    return out


def arc_polyline(x0: float, y0: float, h0: float, length: float, curvature: float, step: float = 4.0) -> np.ndarray:
    """Points of a constant-curvature arc (a straight segment when ``curvature`` is 0), (N, 2).

    A straight segment is returned as its 2 end points: polylines stay coarse where straight.
    """
    if abs(curvature) < 1e-9:
        return np.array([[x0, y0], [x0 + length * np.cos(h0), y0 + length * np.sin(h0)]])
    n = max(2, int(np.ceil(length / step)) + 1)
    s = np.linspace(0.0, length, n)
    h = h0 + curvature * s
    x = x0 + (np.sin(h) - np.sin(h0)) / curvature
    y = y0 - (np.cos(h) - np.cos(h0)) / curvature
    return np.stack([x, y], axis=1)


def hermite_connector(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, n: int = 14, tangent: float = 1.0) -> np.ndarray:
    """Quintic Hermite curve from pose (p0, h0) to (p1, h1) with zero second derivative at both ends.

    Zero end curvature lets the curvature (hence a follower's yaw rate) ramp up smoothly from the
    straight approach lanes instead of jumping. ``tangent`` scales the end tangents relative to the
    chord length.
    """
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    chord = float(np.hypot(*(p1 - p0)))
    m0 = tangent * chord * np.array([np.cos(h0), np.sin(h0)])
    m1 = tangent * chord * np.array([np.cos(h1), np.sin(h1)])
    return _hermite_basis(n) @ np.array([p0, m0, p1, m1])


_BASIS: dict[int, np.ndarray] = {}


def _hermite_basis(n: int) -> np.ndarray:
    """(n, 4) quintic Hermite basis (p0, m0, p1, m1 weights; zero second derivatives at the ends)."""
    if n not in _BASIS:
        t = np.linspace(0.0, 1.0, n)
        t3, t4, t5 = t**3, t**4, t**5
        _BASIS[n] = np.stack(
            [
                1 - 10 * t3 + 15 * t4 - 6 * t5,
                t - 6 * t3 + 8 * t4 - 3 * t5,
                10 * t3 - 15 * t4 + 6 * t5,
                -4 * t3 + 7 * t4 - 3 * t5,
            ],
            axis=1,
        )
    return _BASIS[n]


class _LazyPaths(dict):
    """lane id -> Polyline, built on first access (most lanes of a map are never queried)."""

    def __init__(self) -> None:
        super().__init__()
        self.centerlines: dict[int, np.ndarray] = {}

    def __missing__(self, lane_id: int) -> Polyline:
        p = Polyline(self.centerlines[lane_id])
        self[lane_id] = p
        return p


@dataclass
class RoadMap:
    """Lanes, drivable polygons and per-lane polylines of a generated map.

    :param lanes: the scene lanes (connectors included)
    :param areas: typed drivable polygons
    :param paths: lane id -> :class:`Polyline` of its centreline
    :param info: builder-specific ids (e.g. ``"lanes"`` per direction, ``"entry"`` per arm)
    """

    lanes: list[Lane] = field(default_factory=list)
    areas: list[DrivableArea] = field(default_factory=list)
    paths: dict[int, Polyline] = field(default_factory=lambda: _LazyPaths())
    info: dict = field(default_factory=dict)

    def add_lane(self, lane: Lane) -> Lane:
        self.lanes.append(lane)
        self.paths.centerlines[lane.id] = lane.centerline
        return lane

    def lane(self, lane_id: int) -> Lane:
        index = self.info.get("_index")
        if index is None or len(index) != len(self.lanes):
            index = self.info["_index"] = {lane.id: lane for lane in self.lanes}
        lane = index.get(lane_id)
        if lane is None or lane.id != lane_id:
            for lane in self.lanes:  # lanes replaced or renumbered since the index was built
                if lane.id == lane_id:
                    return lane
            raise KeyError(lane_id)
        return lane

    def chain(self, lane_ids: list[int]) -> Polyline:
        """One polyline through consecutive lanes (shared joint points merged); built once per lane sequence.

        Single-lane chains are the lane's own polyline. Do not change the lanes' centrelines afterwards.
        """
        key = tuple(int(v) for v in lane_ids)
        if len(key) == 1:
            return self.paths[key[0]]
        cache = self.info.setdefault("_chains", {})
        if key not in cache:
            cache[key] = self._chain(key)
        return cache[key]

    def _chain(self, lane_ids: tuple[int, ...]) -> Polyline:
        cls = self.paths.centerlines
        pts = [cls[lane_ids[0]]]
        for lid in lane_ids[1:]:
            xy = cls[lid]
            if np.hypot(*(xy[0] - pts[-1][-1])) < 1e-6:
                xy = xy[1:]
            pts.append(xy)
        return Polyline(np.concatenate(pts, axis=0))


def _band_polygon(ref: Polyline, d_left: float, d_right: float) -> np.ndarray:
    """Polygon between the offsets ``d_left`` (> ``d_right``) of a reference polyline."""
    left = ref.offset(d_left)
    right = ref.offset(d_right)
    return np.concatenate([right, left[::-1]], axis=0)


def build_road(
    n_lanes: int,
    lane_width: float,
    speed_limit: float,
    length: float,
    curvature: float = 0.0,
    n_opposite: int = 0,
    shoulder_right: float = 0.5,
    shoulder_left: float = 0.5,
    first_id: int = 1,
) -> RoadMap:
    """A multi-lane road starting at the origin heading +x (curving with ``curvature``, 1/m, left positive).

    Lanes in the reference direction are numbered from the right (index 0 is the rightmost, kerb-side
    lane); ``n_opposite`` lanes run the other way on the left (a two-way road without median).
    ``info["lanes"]`` lists the forward lane ids right to left, ``info["opposite"]`` the opposite ones
    (nearest the centre line first), ``info["ref"]`` is the polyline of the centre line between the two
    directions (the left edge of the forward lanes), ``info["d_right"]`` / ``info["d_left"]`` the lateral
    offsets of the drivable edges from it.
    """
    rm = RoadMap()
    ref = Polyline(arc_polyline(0.0, 0.0, 0.0, length, curvature))
    ids = [first_id + i for i in range(n_lanes)]
    opp = [first_id + n_lanes + i for i in range(n_opposite)]
    for i, lid in enumerate(ids):
        d = -(n_lanes - i - 0.5) * lane_width
        cl = ref.offset(d)
        rm.add_lane(
            Lane(
                id=lid,
                centerline=cl,
                width=np.full(len(cl), lane_width),
                speed_limit=speed_limit,
                left_neighbor=ids[i + 1] if i + 1 < n_lanes else None,
                right_neighbor=ids[i - 1] if i > 0 else None,
            )
        )
    for i, lid in enumerate(opp):
        cl = ref.offset((i + 0.5) * lane_width)[::-1].copy()
        rm.add_lane(
            Lane(
                id=lid,
                centerline=cl,
                width=np.full(len(cl), lane_width),
                speed_limit=speed_limit,
                left_neighbor=None if i == 0 else opp[i - 1],
                right_neighbor=opp[i + 1] if i + 1 < n_opposite else None,
            )
        )
    d_right = -n_lanes * lane_width - shoulder_right
    d_left = n_opposite * lane_width + shoulder_left
    rm.areas.append(DrivableArea(kind="road", exterior=_band_polygon(ref, d_left, d_right)))
    rm.info.update(lanes=ids, opposite=opp, ref=ref, d_right=d_right, d_left=d_left)
    return rm


def _arm_directions(a: int) -> tuple[float, tuple[float, float], tuple[float, float]]:
    """Heading of traffic entering from arm ``a``, its direction and its right-hand normal."""
    phi = np.pi / 2 + a * np.pi / 2
    c, s = np.cos(phi), np.sin(phi)
    return phi, (float(c), float(s)), (float(s), float(-c))


_ARMS = [_arm_directions(a) for a in range(4)]


def build_intersection(
    n_lanes: int,
    lane_width: float,
    speed_limit: float,
    corner_radius: float,
    arm_length: float,
    first_id: int = 1,
    shoulder: float = 0.5,
) -> RoadMap:
    """A signalised 4-way intersection centred at the origin, ``n_lanes`` per direction on every arm.

    Arms: 0 south (entering traffic heads north, +y), 1 east, 2 north, 3 west. Entry lane ``j`` of an
    arm is the ``j``-th lane from the centre line (0 = leftmost). Connectors: left turns from lane 0
    into the leftmost exit lane, right turns from the rightmost lane into the rightmost exit lane,
    straight connectors lane to lane. The intersection polygon is the square between the arms with
    kerb fillets; the stop lines lie at its edges. ``corner_radius`` is the radius of the lane centre
    line's corner arc minus half a lane (the connectors of right turns follow it); the drivable surface
    extends ``shoulder`` beyond the outer lane edges (gutter and kerb offset), so the kerb fillet radius
    is ``corner_radius - shoulder``.

    ``info``: ``"entry"`` [arm][j] and ``"exit"`` [arm][j] lane ids, ``"connectors"`` mapping
    (arm, j, turn) -> connector id with turn in "left" / "straight" / "right", ``"half"`` the box
    half size, ``"road_half"`` the half road width.
    """
    rm = RoadMap()
    half_road = n_lanes * lane_width
    b = half_road + corner_radius
    nid = first_id
    entry: list[list[int]] = []
    exit_: list[list[int]] = []
    geo = []
    far, near = -(b + arm_length), -b
    for a in range(4):
        phi, (ux, uy), (rx, ry) = _ARMS[a]
        geo.append((phi, np.array([ux, uy]), np.array([rx, ry])))
        ent, ext = [], []
        # scalar arithmetic: the same operations as on the 2-vectors, without numpy's per-call cost
        for j in range(n_lanes):
            off = (j + 0.5) * lane_width
            cl = np.array([[far * ux + off * rx, far * uy + off * ry], [near * ux + off * rx, near * uy + off * ry]])
            rm.add_lane(Lane(id=nid, centerline=cl, width=np.array([lane_width, lane_width]), speed_limit=speed_limit))
            ent.append(nid)
            nid += 1
        for j in range(n_lanes):
            off = (j + 0.5) * lane_width
            cl = np.array([[near * ux - off * rx, near * uy - off * ry], [far * ux - off * rx, far * uy - off * ry]])
            rm.add_lane(Lane(id=nid, centerline=cl, width=np.array([lane_width, lane_width]), speed_limit=speed_limit))
            ext.append(nid)
            nid += 1
        entry.append(ent)
        exit_.append(ext)
    by_id = {lane.id: lane for lane in rm.lanes}
    for a in range(4):
        for j in range(n_lanes):
            lane = by_id[entry[a][j]]
            lane.left_neighbor = entry[a][j - 1] if j > 0 else None
            lane.right_neighbor = entry[a][j + 1] if j + 1 < n_lanes else None
            lane = by_id[exit_[a][j]]
            lane.left_neighbor = exit_[a][j - 1] if j > 0 else None
            lane.right_neighbor = exit_[a][j + 1] if j + 1 < n_lanes else None
    connectors: dict[tuple[int, int, str], int] = {}
    for a in range(4):
        phi_a = geo[a][0]
        for j in range(n_lanes):
            turns = [("straight", (a + 2) % 4, j)]
            if j == 0:
                turns.append(("left", (a + 3) % 4, 0))
            if j == n_lanes - 1:
                turns.append(("right", (a + 1) % 4, n_lanes - 1))
            src = by_id[entry[a][j]]
            for turn, bb, k in turns:
                dst = by_id[exit_[bb][k]]
                p0, p1 = src.centerline[-1], dst.centerline[0]
                phi_b = geo[bb][0] + np.pi
                if turn == "straight":
                    cl = np.array([p0, p1])
                else:
                    cl = hermite_connector(p0, phi_a, p1, phi_b, n=16, tangent=1.05)
                rm.add_lane(
                    Lane(
                        id=nid,
                        centerline=cl,
                        width=np.array([lane_width] * len(cl)),
                        speed_limit=speed_limit,
                        successors=[dst.id],
                        predecessors=[src.id],
                        is_connector=True,
                        intersection_id=0,
                    )
                )
                src.successors.append(nid)
                dst.predecessors.append(nid)
                connectors[(a, j, turn)] = nid
                nid += 1
    # drivable polygons: four arms (road) and the filleted box (intersection)
    for a in range(4):
        _, u, r = geo[a]
        c0, c1 = -b * u, -(b + arm_length) * u
        hw = half_road + shoulder
        ring = np.stack([c0 + hw * r, c1 + hw * r, c1 - hw * r, c0 - hw * r])
        rm.areas.append(DrivableArea(kind="road", exterior=ring))
    ang = np.linspace(0.0, np.pi / 2, 7)
    ring = []
    fillet = corner_radius - shoulder
    for cx, cy, start in ((b, -b, np.pi), (b, b, 1.5 * np.pi), (-b, b, 0.0), (-b, -b, 0.5 * np.pi)):
        th = start - ang
        ring.append(np.stack([cx + fillet * np.cos(th), cy + fillet * np.sin(th)], axis=1))
    ring = np.concatenate(ring, axis=0)[::-1].copy()
    rm.areas.append(DrivableArea(kind="intersection", exterior=ring))
    rm.info.update(entry=entry, exit=exit_, connectors=connectors, half=b, road_half=half_road, geo=geo)
    return rm


def build_merge(
    n_lanes: int,
    lane_width: float,
    speed_limit: float,
    length: float,
    merge_start: float,
    merge_length: float,
    first_id: int = 1,
) -> RoadMap:
    """A straight road along +x with an on-ramp acceleration lane on the right that tapers into lane 0.

    The ramp lane runs beside the rightmost lane until ``merge_start`` and then shifts into it over
    ``merge_length`` (quintic profile); its successor is the rightmost lane. ``info["lanes"]`` holds
    the main lanes right to left, ``info["ramp"]`` the ramp lane id and ``info["merge_end"]`` the x of
    the taper's end.
    """
    rm = build_road(n_lanes, lane_width, speed_limit, length, first_id=first_id + 1)
    ramp_id = first_id
    main0 = rm.info["lanes"][0]
    y0 = -(n_lanes - 0.5) * lane_width
    xs = np.array([0.0, merge_start])
    tx = np.linspace(0.0, 1.0, 9)[1:]
    prof = 10 * tx**3 - 15 * tx**4 + 6 * tx**5
    x = np.concatenate([xs, merge_start + merge_length * tx])
    y = np.concatenate([np.full(2, y0 - lane_width), y0 - lane_width * (1.0 - prof)])
    # the ramp ends where it has joined lane 0; lane 0 continues (its own polyline is unchanged)
    cl = np.stack([x, y], axis=1)
    lane = Lane(
        id=ramp_id,
        centerline=cl,
        width=np.full(len(cl), lane_width),
        speed_limit=speed_limit,
        successors=[main0],
        left_neighbor=main0,
    )
    rm.add_lane(lane)
    rm.lane(main0).predecessors.append(ramp_id)
    rm.lane(main0).right_neighbor = ramp_id
    # ramp drivable polygon: the lane band plus a 0.5 m shoulder on its right, up to the taper end
    path = rm.paths[ramp_id]
    right = path.offset(-0.5 * lane_width - 0.5)
    left = path.offset(0.5 * lane_width)
    rm.areas.append(DrivableArea(kind="road", exterior=np.concatenate([right, left[::-1]], axis=0)))
    rm.info.update(ramp=ramp_id, merge_start=merge_start, merge_end=merge_start + merge_length)
    return rm
