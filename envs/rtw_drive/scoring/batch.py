"""Input checks and batching: plan validation, the ego-to-world transform (:func:`to_world`), and :class:`Batch`,
the per-call view of the scenes' caches (map masks, one flat agent table, the per-scene rows the passes read).

The scoring modules import one way: :mod:`~rtw_drive.scoring.batch` (builds the batch from the caches) ->
:mod:`~rtw_drive.scoring.passes` (scores tracked states against a batch) -> :mod:`~rtw_drive.scoring.cache` (builds
a scene's cache, scoring its reference and human trajectories with the passes) -> :mod:`~rtw_drive.scoring.api`.
This module knows a cache only by the attributes it reads (``SceneCache`` is imported for annotations only).
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from typing import TYPE_CHECKING

import numpy as np
import shapely

from rtw_drive.scenes.scene import N_STATES
from rtw_drive.scoring import kernels
from rtw_drive.scoring.geometry import (
    EdgeBands,
    MaskBank,
    SegmentBank,
    edge_bands,
    ego_corners,
    inside_polygon,
    ring_segments,
    wrap_angle,
)
from rtw_drive.scoring.tracking import (
    ACCEL,
    N_STATE_FIELDS,
    YAW_ACCEL,
    YAW_RATE,
)

if TYPE_CHECKING:
    from rtw_drive.scoring.cache import SceneCache


ON_INVALID = ("raise", "zero")

#: The masks of a scene's :class:`~rtw_drive.scoring.geometry.MultiMask`, in this order (built by
#: :mod:`~rtw_drive.scoring.cache`, read by :mod:`~rtw_drive.scoring.passes`).
DRIVABLE, INTERSECTION, ON_ROUTE, NEAR_ROUTE = 0, 1, 2, 3

DT = 0.1

#: Per-scene cache attributes packed into one float row per scene (:meth:`Batch.take`): name, size.
_ROW_FIELDS = ("pose", "start_progress", "human_plan", "human_ol_collide", "past_lon", "past_heading")
#: Per-variant values packed into one float row per scene (:meth:`Batch.take_variant`).
_VARIANT_FIELDS = ("init", "prev_init", "ref_pdms", "ref_epdms")
_HUMAN_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc")
#: Columns of the packed per-agent table: name, width (the (A, 41, 4) states and (A, 41) flags flattened).
_AGENT_FIELDS = (
    ("agent_xyhv", N_STATES * 4), ("agent_valid", N_STATES), ("agent_hl", 1), ("agent_hw", 1), ("agent_radius", 1),
    ("agent_static", 1), ("agent_first_speed", 1), ("agent_contact_t0", 1), ("agent_bounds", 4),
    ("agent_window_bounds", None),
)  # fmt: skip

#: The broad phase's time windows (first step of each; the last runs to the end) and how many steps past its window
#: an agent's box reaches (TTC's longest projection).
PAIR_WINDOW_WIDTH = 5
PAIR_WINDOW_STARTS = np.arange(0, N_STATES - 1, PAIR_WINDOW_WIDTH)
PAIR_WINDOW_LOOKAHEAD = 9


def agent_window_bounds(xyhv: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(A, W, 4) bounds (x min, y min, x max, y max) of each agent's centres at the steps it is present from the
    first step of each window of :data:`PAIR_WINDOW_STARTS` to :data:`PAIR_WINDOW_LOOKAHEAD` steps past its last
    (an empty set gives an empty box: +inf min, -inf max)."""
    n_t = xyhv.shape[1]
    xs = np.where(valid, xyhv[..., 0], np.nan)
    ys = np.where(valid, xyhv[..., 1], np.nan)
    ends = [*PAIR_WINDOW_STARTS[1:], n_t]
    out = np.empty((len(xyhv), len(PAIR_WINDOW_STARTS), 4))
    for w, (t0, t1) in enumerate(zip(PAIR_WINDOW_STARTS, ends, strict=True)):
        t1 = min(int(t1) + PAIR_WINDOW_LOOKAHEAD, n_t)
        with np.errstate(invalid="ignore"):
            out[:, w, 0], out[:, w, 1] = np.fmin.reduce(xs[:, t0:t1], axis=1), np.fmin.reduce(ys[:, t0:t1], axis=1)
            out[:, w, 2], out[:, w, 3] = np.fmax.reduce(xs[:, t0:t1], axis=1), np.fmax.reduce(ys[:, t0:t1], axis=1)
    return np.where(np.isnan(out), np.array([np.inf, np.inf, -np.inf, -np.inf]), out)


def states_from_xyhv(xyhv: np.ndarray) -> np.ndarray:
    """(41, 9) states from (41, 4) x, y, heading, speed: acceleration, yaw rate and yaw acceleration by finite
    differences (for :func:`rtw_drive.scoring.api.score_states`)."""
    hs = np.asarray(xyhv, dtype=np.float64)
    out = np.zeros((N_STATES, N_STATE_FIELDS))
    out[:, :4] = hs
    out[:, ACCEL] = np.gradient(hs[:, 3], DT)
    out[:, YAW_RATE] = np.gradient(np.unwrap(hs[:, 2]), DT)
    out[:, YAW_ACCEL] = np.gradient(out[:, YAW_RATE], DT)
    return out


def _packed(cache: SceneCache, key, build):
    """A packed array of the cache, built once and kept in ``cache.packed`` (dropped with the cache's copies)."""
    value = cache.packed.get(key)
    if value is None:
        value = build()
        cache.packed[key] = value
    return value


def _row_layout(names, values) -> tuple[np.ndarray, dict[str, tuple[int, int, tuple, np.dtype]]]:
    """One float row of the values, and where each lies in it (start, stop, shape, dtype)."""
    arrays = [np.asarray(v) for v in values]
    layout, at = {}, 0
    for name, arr in zip(names, arrays, strict=True):
        layout[name] = (at, at + arr.size, arr.shape, arr.dtype)
        at += arr.size
    return np.concatenate([a.astype(np.float64).ravel() for a in arrays]), layout


def _scene_row(cache: SceneCache):
    return _packed(cache, "row", lambda: _row_layout(_ROW_FIELDS, [getattr(cache, n) for n in _ROW_FIELDS]))


def _variant_row(cache: SceneCache, navsim_compat: bool):
    def build():
        v = cache.variant(navsim_compat)
        names = (*_VARIANT_FIELDS, *(f"human:{k}" for k in _HUMAN_KEYS))
        return _row_layout(names, [*(getattr(v, n) for n in _VARIANT_FIELDS), *(v.human[k] for k in _HUMAN_KEYS)])

    return _packed(cache, ("variant", bool(navsim_compat)), build)


def _agent_table(cache: SceneCache) -> np.ndarray:
    def build():
        n = len(cache.agent_hl)
        return np.concatenate([np.asarray(getattr(cache, name), dtype=np.float64).reshape(n, _agent_width(width))
                               for name, width in _AGENT_FIELDS], axis=1)  # fmt: skip

    return _packed(cache, "agents", build)


def _agent_width(width: int | None) -> int:
    return 4 * len(PAIR_WINDOW_STARTS) if width is None else width


def _unpack(table: np.ndarray, where: tuple, cidx: np.ndarray) -> np.ndarray:
    lo, hi, shape, dtype = where
    out = table[cidx, lo:hi].reshape(len(cidx), *shape)
    return out if dtype == np.float64 else out.astype(dtype)


class Batch:
    """The per-call view of the scenes involved: map masks, agents gathered across scenes into one flat table, and
    the per-scene values the passes read (gathered from rows packed once per cache, :meth:`take`).

    :param caches: the scenes' caches; a plan's row ``cidx`` indexes this list
    """

    def __init__(self, caches: list[SceneCache]) -> None:
        self.caches = caches
        self._stacked: dict = {}
        self._near_route: SegmentBank | None = None
        self._lanes: tuple | None = None
        self._lane_bands: EdgeBands | None = None
        self._red: tuple | None = None
        self._agent_trig: tuple[np.ndarray, np.ndarray] | None = None
        n_s = len(caches)
        self.masks = MaskBank([c.masks for c in caches])
        self.routes = np.array([c.route for c in caches], dtype=object)
        # agents: one flat table (global id = offset of the scene + local index)
        counts = np.array([len(c.agent_hl) for c in caches], dtype=np.int64)
        self.agent_count = counts
        self.agent_offset = np.concatenate([[0], np.cumsum(counts)[:-1]]) if n_s else np.zeros(0, dtype=np.int64)
        with_agents = [c for c in caches if len(c.agent_hl)]
        width = sum(_agent_width(w) for _, w in _AGENT_FIELDS)
        table = np.concatenate([_agent_table(c) for c in with_agents]) if with_agents else np.zeros((0, width))
        cols, at = {}, 0
        for name, w in _AGENT_FIELDS:
            w = _agent_width(w)
            cols[name] = table[:, at : at + w]
            at += w
        n_a = len(table)
        self.xyhv = np.ascontiguousarray(cols["agent_xyhv"]).reshape(n_a, N_STATES, 4)
        self.valid = cols["agent_valid"] != 0.0
        self.hl, self.hw = np.ascontiguousarray(cols["agent_hl"][:, 0]), np.ascontiguousarray(cols["agent_hw"][:, 0])
        self.radius = np.ascontiguousarray(cols["agent_radius"][:, 0])
        self.static = cols["agent_static"][:, 0] != 0.0
        # speed when first present (NC's stopped test); touching the ego footprint at t = 0 (left out of EPDMS)
        self.first_speed = np.ascontiguousarray(cols["agent_first_speed"][:, 0])
        self.contact_t0 = cols["agent_contact_t0"][:, 0] != 0.0
        self.bounds = np.ascontiguousarray(cols["agent_bounds"])  # (A, 4) swept bounds of the centres
        # (4, A, W): per time window of the broad phase (agent_window_bounds)
        windows = cols["agent_window_bounds"].reshape(n_a, len(PAIR_WINDOW_STARTS), 4)
        self.window_bounds = np.ascontiguousarray(windows.transpose(2, 0, 1))
        # float32 centres relative to each scene's ego pose, for the broad-phase distance tests only
        rel = np.concatenate([c.agent_rel32 for c in with_agents]) if with_agents else np.zeros((0, N_STATES, 2), np.float32)
        self.ax, self.ay = np.ascontiguousarray(rel[..., 0]), np.ascontiguousarray(rel[..., 1])
        self.n_agents = int(counts.sum())
        self.origin = np.array([c.pose[:2] for c in caches]).reshape(n_s, 2)
        self.start_progress = np.array([c.start_progress for c in caches])

    @property
    def agent_trig(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, 41) cosine and sine of the agents' headings (computed on first use)."""
        if self._agent_trig is None:
            heading = self.xyhv[..., 2]
            self._agent_trig = (np.ascontiguousarray(np.cos(heading)), np.ascontiguousarray(np.sin(heading)))
        return self._agent_trig

    def agents_of(self, cidx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every (row, global agent id) of the rows' scenes, in row order then agent order."""
        cnt = self.agent_count[cidx]
        rows = np.repeat(np.arange(len(cidx)), cnt)
        local = np.arange(len(rows)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        return rows, self.agent_offset[cidx][rows] + local

    def _rows(self, key, row_of) -> tuple[np.ndarray, dict] | None:
        """The stacked packed rows of every scene, or None when the caches' layouts differ."""
        hit = self._stacked.get(key)
        if hit is None:
            packed = [row_of(c) for c in self.caches]
            layout = packed[0][1] if packed else {}
            if any(p[1] != layout for p in packed):
                return None
            hit = (np.stack([p[0] for p in packed]) if packed else np.zeros((0, 0)), layout)
            self._stacked[key] = hit
        return hit

    def take(self, name: str, cidx: np.ndarray) -> np.ndarray:
        """A per-scene cache attribute for each plan (from the rows packed once per cache; other attributes are
        stacked once per batch)."""
        if name in _ROW_FIELDS:
            rows = self._rows("row", _scene_row)
            if rows is not None:
                table, layout = rows
                return _unpack(table, layout[name], cidx)
        arr = self._stacked.get(name)
        if arr is None:
            arr = np.stack([np.asarray(getattr(c, name)) for c in self.caches])
            self._stacked[name] = arr
        return arr[cidx]

    def take_variant(self, name: str, cidx: np.ndarray, navsim_compat: bool) -> np.ndarray:
        """An attribute of the scenes' :class:`~rtw_drive.scoring.cache.ScoringVariant` for each plan; ``human:<key>``
        gives the human trajectory's sub-score ``key`` (the human filter's input)."""
        rows = self._rows(("variant", bool(navsim_compat)), lambda c: _variant_row(c, navsim_compat))
        if rows is not None and name in rows[1]:
            return _unpack(rows[0], rows[1][name], cidx)
        key = (name, bool(navsim_compat))
        arr = self._stacked.get(key)
        if arr is None:
            variants = [c.variant(navsim_compat) for c in self.caches]
            if name.startswith("human:"):
                arr = np.array([v.human[name.split(":", 1)[1]] for v in variants], dtype=np.float64)
            else:
                arr = np.stack([np.asarray(getattr(v, name), dtype=np.float64) for v in variants])
            self._stacked[key] = arr
        return arr[cidx]

    @property
    def near_route(self) -> SegmentBank:
        """Whether points are within 0.5 m of their scene's route centreline, all scenes at once (built on first use)."""
        if self._near_route is None:
            self._near_route = SegmentBank([c.near_route for c in self.caches])
        return self._near_route

    def _lane_table(self) -> tuple:
        """Every scene's lane polygons in one flat array (prepared), their bounds, and each scene's offset and count."""
        if self._lanes is None:
            geoms = [np.asarray(c.lane_tree.geometries, dtype=object) for c in self.caches]
            count = np.array([len(g) for g in geoms], dtype=np.int64)
            polys = np.concatenate(geoms) if geoms else np.zeros(0, dtype=object)
            shapely.prepare(polys)
            bounds = shapely.bounds(polys) if len(polys) else np.zeros((0, 4))
            self._lanes = (polys, bounds, np.concatenate([[0], np.cumsum(count)[:-1]]), count)
        return self._lanes

    def red_table(self) -> tuple:
        """Every scene's red on-route connectors in flat arrays: polygons, bounds (R, 4), red steps (R, 41), and each
        scene's offset and count."""
        if self._red is None:
            count = np.array([len(c.red_polys) for c in self.caches], dtype=np.int64)
            with_red = [c for c in self.caches if c.red_polys]
            polys = np.array([p for c in with_red for p in c.red_polys], dtype=object)
            bounds = np.concatenate([c.red_bounds for c in with_red]) if with_red else np.zeros((0, 4))
            steps = np.concatenate([c.red_steps for c in with_red]) if with_red else np.zeros((0, N_STATES), dtype=bool)
            self._red = (polys, bounds, steps, np.concatenate([[0], np.cumsum(count)[:-1]]), count)
        return self._red

    def multi_lane(self, cidx: np.ndarray, states: np.ndarray) -> np.ndarray:
        """For (K,) rows and (K, >=3) rear-axle states: True where the ego is in several lanes at once (NAVSIM's rule:
        more than one lane or lane-connector polygon strictly contains a footprint corner, and no polygon contains
        all four), all scenes in one vectorised test. Compiled: row by row, the ray-crossing test of
        :func:`~rtw_drive.scoring.geometry.inside_polygon` (a row with a corner within rounding of a lane's boundary
        takes the shapely path)."""
        k = len(cidx)
        if not k:
            return np.zeros(0, dtype=bool)
        if kernels.backend() == "numba":
            polys, bounds, offset, count = self._lane_table()
            if self._lane_bands is None:
                self._lane_bands = edge_bands(*ring_segments(polys))
            state = np.empty(k, dtype=np.int8)
            corners = np.ascontiguousarray(ego_corners(states))  # (K, 4, 2)
            _multi_lane_kernel(np.asarray(cidx, dtype=np.int64), corners, offset, count, bounds, self._lane_bands, state)
            out = state == 1
            left = np.flatnonzero(state < 0)
            if len(left):
                out[left] = self._multi_lane_numpy(np.asarray(cidx)[left], states[left])
            return out
        return self._multi_lane_numpy(cidx, states)

    def _multi_lane_numpy(self, cidx: np.ndarray, states: np.ndarray) -> np.ndarray:
        """:meth:`multi_lane` with shapely's ``contains_xy`` on the corners inside a lane's bounds."""
        k = len(cidx)
        polys, bounds, offset, count = self._lane_table()
        corners = ego_corners(states).reshape(-1, 2)  # (4K, 2)
        scene = np.repeat(cidx, 4)
        cnt = count[scene]
        point = np.repeat(np.arange(4 * k), cnt)
        local = np.arange(len(point)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        lane = offset[scene][point] + local
        px, py, b = corners[point, 0], corners[point, 1], bounds[lane]
        near = (px >= b[:, 0]) & (px <= b[:, 2]) & (py >= b[:, 1]) & (py <= b[:, 3])
        point, local, lane = point[near], local[near], lane[near]
        inside = shapely.contains_xy(polys[lane], corners[point, 0], corners[point, 1])
        counts = np.zeros((k, int(count.max(initial=0)) or 1), dtype=np.int64)
        np.add.at(counts, (point[inside] // 4, local[inside]), 1)
        return ((counts > 0).sum(axis=1) > 1) & ~(counts == 4).any(axis=1)


@kernels.jit
def _multi_lane_kernel(rows, corners, offset, count, bounds, bands, out):  # pragma: no cover - compiled
    """:meth:`Batch.multi_lane` row by row: 1 where more than one lane strictly holds a corner and none holds all
    four, 0 where not, -1 where a corner's test is undecided (on or within rounding of a lane's boundary)."""
    for i in range(len(rows)):
        s = rows[i]
        holding = 0
        all_four = False
        undecided = False
        for lane in range(offset[s], offset[s] + count[s]):
            inside = 0
            for j in range(4):
                r = inside_polygon(corners[i, j, 0], corners[i, j, 1], lane, bounds, bands)
                if r < 0:
                    undecided = True
                inside += r == 1
            holding += inside > 0
            all_four = all_four or inside == 4
        out[i] = -1 if undecided else (1 if holding > 1 and not all_four else 0)


_BATCHES: OrderedDict[tuple[int, ...], Batch] = OrderedDict()
_BATCH_LRU = 2
#: Most scenes the pool holds (its rows are small: about 50 kB of rasters and tables per navtest scene).
POOL_MAX_SCENES = 4096


class _Pool:
    """One :class:`Batch` over the scenes scored lately, reused by every call whose scenes it all holds.

    Training scores a new subset of a fixed scene set at every step; gathering that subset's maps and agents into a
    per-call view costs about 25 us per scene, the pool's row lookup about 0.1 us. Scenes seen once are remembered
    weakly (``seen``); a call that misses the pool but finds at least half of its scenes seen before (evidence that
    scenes come back) rebuilds the pool with them once the calls it missed since its last build held as many scenes
    as it does. So a one-pass sweep over new scenes never builds it, and the builds cost at most as much as the
    per-call views of the calls that missed; a fixed set of scenes is pooled after a few calls. The pool holds
    its caches (and so keeps their ids unique) until :func:`clear_batches`, or until it outgrows
    :data:`POOL_MAX_SCENES` and starts over from the scenes seen lately.
    """

    def __init__(self) -> None:
        self.batch: Batch | None = None
        self.rows: dict[int, int] = {}
        self.seen: weakref.WeakValueDictionary[int, SceneCache] = weakref.WeakValueDictionary()
        self.ready: set[bool] = set()  # the values of navsim_compat whose variants every pooled cache has
        self.missed = 0  # scenes of the calls the pool missed since it was built

    def lookup(self, key: tuple[int, ...], navsim_compat: bool) -> np.ndarray | None:
        if self.batch is None:
            return None
        if navsim_compat not in self.ready:
            # the pool's per-variant rows cover all its scenes: never build a variant no call asked for
            if not all(navsim_compat in c.variants for c in self.batch.caches):
                return None
            self.ready.add(navsim_compat)
        rows = self.rows
        try:
            return np.array([rows[k] for k in key], dtype=np.int64)
        except KeyError:
            return None

    def note(self, caches: list[SceneCache], key: tuple[int, ...]) -> None:
        """Remember a missed call's caches; rebuild the pool when scenes come back."""
        known = sum(1 for k in key if k in self.rows or k in self.seen)
        for k, c in zip(key, caches, strict=True):
            if k not in self.rows:
                self.seen[k] = c
        self.missed += len(key)
        if 2 * known < len(key) or self.missed < len(self.rows):
            return
        self._build(list(self.seen.values()))
        self.seen = weakref.WeakValueDictionary()

    def add(self, caches: list[SceneCache]) -> int:
        """Pool these caches now (with the pooled ones, or instead of them past :data:`POOL_MAX_SCENES`)."""
        fresh = list({id(c): c for c in caches if id(c) not in self.rows}.values())
        if fresh:
            self._build(fresh)
            for k in self.rows:
                self.seen.pop(k, None)
        return len(self.rows)

    def _build(self, fresh: list[SceneCache]) -> None:
        """Rebuild the pool's batch over its caches and ``fresh`` ones (only the last :data:`POOL_MAX_SCENES` of
        ``fresh`` where both together would exceed it)."""
        pool = list(self.batch.caches) if self.batch is not None else []
        if len(pool) + len(fresh) > POOL_MAX_SCENES:
            pool = []
        pool = (pool + fresh)[-POOL_MAX_SCENES:]
        self.batch = Batch(pool)
        self.rows = {id(c): i for i, c in enumerate(pool)}
        self.ready = set()
        self.missed = 0


_POOL = _Pool()


def pool_caches(caches: list[SceneCache]) -> int:
    """Put these caches into the scene pool now (see :class:`_Pool`; a scene set known in advance, such as a
    training set, then skips the few calls the pool would take to fill itself); returns the pool's size."""
    return _POOL.add(list(caches))


def get_batch(caches: list[SceneCache], navsim_compat: bool = True) -> tuple[Batch, np.ndarray]:
    """The gathered view of these caches and each one's row in it: the pool's (:class:`_Pool`) when it holds them
    all, else one of the last few per-call views (callers often score the same scenes again: a group of plans per
    scene, replays, evaluation sweeps) or a new one. A batch holds its caches, so ids stay unique.

    :param caches: the scenes' caches
    :param navsim_compat: the variant the call reads (the pool serves it once every pooled scene has it built)
    """
    key = tuple(map(id, caches))
    rows = _POOL.lookup(key, bool(navsim_compat))
    if rows is not None:
        return _POOL.batch, rows
    batch = _BATCHES.get(key)
    if batch is None:
        batch = Batch(caches)
        _BATCHES[key] = batch
        while len(_BATCHES) > _BATCH_LRU:
            _BATCHES.popitem(last=False)
        _POOL.note(caches, key)
    else:
        _BATCHES.move_to_end(key)
    return batch, np.arange(len(caches), dtype=np.int64)


def clear_batches() -> None:
    """Forget the kept batches and the pool (benchmarks time the per-call view fresh)."""
    global _POOL
    _BATCHES.clear()
    _POOL = _Pool()


def to_world(pose: np.ndarray, plans: np.ndarray) -> np.ndarray:
    """Ego-frame (..., 3) poses to the world frame of ``pose`` (broadcast against them)."""
    pose = np.asarray(pose, dtype=np.float64)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    x = pose[..., 0] + c * plans[..., 0] - s * plans[..., 1]
    y = pose[..., 1] + s * plans[..., 0] + c * plans[..., 1]
    return np.stack([x, y, wrap_angle(plans[..., 2] + pose[..., 2])], axis=-1)


def check_on_invalid(on_invalid: str) -> None:
    if on_invalid not in ON_INVALID:
        raise ValueError(f"on_invalid must be one of {list(ON_INVALID)}, got {on_invalid!r}")


def sanitize(plans: np.ndarray, on_invalid: str, name: str = "plans") -> tuple[np.ndarray, np.ndarray]:
    finite = np.isfinite(plans).all(axis=(1, 2))
    if not finite.all():
        if on_invalid == "raise":
            bad = np.flatnonzero(~finite)
            raise ValueError(
                f"{name} contain NaN or inf (rows {bad[:10].tolist()}); pass on_invalid='zero' to score them 0 instead"
            )
        plans = np.where(np.isfinite(plans), plans, 0.0)
    return plans, ~finite
