"""Input checks and batching: plan validation, the ego-to-world transform, and :class:`_Batch`, the per-call
view of the scenes' caches (map masks and one flat agent table; the last few are kept).
"""

from __future__ import annotations

from collections import OrderedDict
from typing import TYPE_CHECKING

import numpy as np
import shapely

from rtw_drive.scenes.scene import N_STATES
from rtw_drive.scoring.geometry import (
    MaskBank,
    SegmentBank,
    ego_corners,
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


DT = 0.1


def _states_from_xyhv(xyhv: np.ndarray) -> np.ndarray:
    """(41, 9) states from (41, 4) x, y, heading, speed: acceleration, yaw rate and yaw acceleration by finite
    differences (for :func:`rtw_drive.scoring.api.score_states`)."""
    hs = np.asarray(xyhv, dtype=np.float64)
    out = np.zeros((N_STATES, N_STATE_FIELDS))
    out[:, :4] = hs
    out[:, ACCEL] = np.gradient(hs[:, 3], DT)
    out[:, YAW_RATE] = np.gradient(np.unwrap(hs[:, 2]), DT)
    out[:, YAW_ACCEL] = np.gradient(out[:, YAW_RATE], DT)
    return out


def _multi_lane(cache: SceneCache, states: np.ndarray) -> np.ndarray:
    """For (K, >=3) rear-axle states: True where the ego is in several lanes at once (NAVSIM's rule: more than
    one lane or lane-connector polygon strictly contains a footprint corner, and no polygon contains all four)."""
    if not len(states):
        return np.zeros(0, dtype=bool)
    corners = shapely.points(ego_corners(states).reshape(-1, 2))
    point, lane = cache.lane_tree.query(corners, predicate="within")
    counts = np.zeros((len(states), len(cache.lane_tree.geometries)), dtype=np.int64)
    np.add.at(counts, (point // 4, lane), 1)
    return ((counts > 0).sum(axis=1) > 1) & ~(counts == 4).any(axis=1)


class _Batch:
    """The per-call view of the scenes involved: map masks and agents gathered across scenes."""

    def __init__(self, caches: list[SceneCache]) -> None:
        self.caches = caches
        self._stacked: dict = {}
        self._near_route: SegmentBank | None = None
        self.masks = MaskBank([c.masks for c in caches])
        self.routes = np.array([c.route for c in caches], dtype=object)
        self.start_progress = np.array([c.start_progress for c in caches])
        n_s = len(caches)
        self.origin = np.array([c.pose[:2] for c in caches]).reshape(n_s, 2)
        # agents: one flat table (global id = offset of the scene + local index) ...
        counts = np.array([len(c.agent_hl) for c in caches], dtype=np.int64)
        self.agent_offset = np.concatenate([[0], np.cumsum(counts)[:-1]]) if n_s else np.zeros(0, dtype=np.int64)
        with_agents = [c for c in caches if len(c.agent_hl)]

        def cat(attr: str, empty: np.ndarray) -> np.ndarray:
            return np.concatenate([getattr(c, attr) for c in with_agents]) if with_agents else empty

        self.xyhv = cat("agent_xyhv", np.zeros((0, N_STATES, 4)))
        self.valid = cat("agent_valid", np.zeros((0, N_STATES), dtype=bool))
        self.hl, self.hw = cat("agent_hl", np.zeros(0)), cat("agent_hw", np.zeros(0))
        self.radius, self.static = cat("agent_radius", np.zeros(0)), cat("agent_static", np.zeros(0, dtype=bool))
        # speed when first present (NC's stopped test); touching the ego footprint at t = 0 (left out of EPDMS)
        self.first_speed = cat("agent_first_speed", np.zeros(0))
        self.contact_t0 = cat("agent_contact_t0", np.zeros(0, dtype=bool))
        # float32 centres relative to each scene's ego pose, for the broad-phase distance tests only
        rel = cat("agent_rel32", np.zeros((0, N_STATES, 2), dtype=np.float32))
        self.ax, self.ay = np.ascontiguousarray(rel[..., 0]), np.ascontiguousarray(rel[..., 1])
        # ... and small padded (S, A_max) arrays for the (plan, agent) broad phase
        a = max([*counts.tolist(), 1])
        self.pad_bounds = np.tile(np.array([np.inf, np.inf, -np.inf, -np.inf]), (n_s, a, 1))
        self.pad_radius = np.zeros((n_s, a))
        if with_agents:
            rows = np.repeat(np.arange(n_s), counts)
            cols = np.arange(counts.sum()) - np.repeat(self.agent_offset, counts)
            self.pad_bounds[rows, cols] = cat("agent_bounds", np.zeros((0, 4)))
            self.pad_radius[rows, cols] = self.radius
        self.n_agents = int(counts.sum())

    def take(self, name: str, cidx: np.ndarray) -> np.ndarray:
        """A per-scene cache attribute (stacked once per batch) for each plan."""
        arr = self._stacked.get(name)
        if arr is None:
            arr = np.stack([np.asarray(getattr(c, name)) for c in self.caches])
            self._stacked[name] = arr
        return arr[cidx]

    def take_variant(self, name: str, cidx: np.ndarray, navsim_compat: bool) -> np.ndarray:
        """An attribute of the scenes' :class:`~rtw_drive.scoring.cache.ScoringVariant` for each plan; ``human:<key>``
        gives the human trajectory's sub-score ``key`` (the human filter's input)."""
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

    def multi_lane(self, cidx: np.ndarray, states: np.ndarray) -> np.ndarray:
        out = np.zeros(len(cidx), dtype=bool)
        for ci in np.unique(cidx):
            sel = np.flatnonzero(cidx == ci)
            out[sel] = _multi_lane(self.caches[ci], states[sel])
        return out


_BATCHES: OrderedDict[tuple[int, ...], _Batch] = OrderedDict()
_BATCH_LRU = 2


def _get_batch(caches: list[SceneCache]) -> _Batch:
    """The gathered view of these caches; the last few are kept, since callers often score the same scenes again
    (a group of plans per scene, replays, evaluation sweeps). The batch holds the caches, so ids stay unique."""
    key = tuple(id(c) for c in caches)
    batch = _BATCHES.get(key)
    if batch is None:
        batch = _Batch(caches)
        _BATCHES[key] = batch
        while len(_BATCHES) > _BATCH_LRU:
            _BATCHES.popitem(last=False)
    else:
        _BATCHES.move_to_end(key)
    return batch


def _to_world(pose: np.ndarray, plans: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=np.float64)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    x = pose[..., 0] + c * plans[..., 0] - s * plans[..., 1]
    y = pose[..., 1] + s * plans[..., 0] + c * plans[..., 1]
    return np.stack([x, y, wrap_angle(plans[..., 2] + pose[..., 2])], axis=-1)


def _check_on_invalid(on_invalid: str) -> None:
    if on_invalid not in ON_INVALID:
        raise ValueError(f"on_invalid must be one of {list(ON_INVALID)}, got {on_invalid!r}")


def _sanitize(plans: np.ndarray, on_invalid: str, name: str = "plans") -> tuple[np.ndarray, np.ndarray]:
    finite = np.isfinite(plans).all(axis=(1, 2))
    if not finite.all():
        if on_invalid == "raise":
            bad = np.flatnonzero(~finite)
            raise ValueError(
                f"{name} contain NaN or inf (rows {bad[:10].tolist()}); pass on_invalid='zero' to score them 0 instead"
            )
        plans = np.where(np.isfinite(plans), plans, 0.0)
    return plans, ~finite
