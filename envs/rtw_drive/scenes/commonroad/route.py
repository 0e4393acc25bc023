"""The route of a query: the lanelet sequence the logged ego path follows, extended ahead, and the driving
command from its turn.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.commonroad.map import _arclength, _Map, _wrap
from rtw_drive.scenes.commonroad.reader import CommonRoadImportError


def _route(cmap: _Map, path_xy: np.ndarray, path_heading: np.ndarray, extend: float = 120.0) -> tuple[list[int], np.ndarray]:
    """Lanelet sequence the logged path follows (lane changes included), extended ahead through successors."""
    seq: list[int] = []
    change_points: list[np.ndarray] = []
    for xy, h in zip(path_xy, path_heading, strict=True):
        lid = cmap.lane_at(xy, float(h))
        if lid is None or (seq and lid == seq[-1]):
            continue
        if seq and lid in seq:  # matched back onto an earlier lanelet (overlaps at junctions): keep the order
            continue
        seq.append(lid)
        change_points.append(xy)
    if not seq:
        raise CommonRoadImportError(f"{cmap.path}: the ego's logged path lies off every lanelet")
    # extend ahead through the successor whose direction changes least, until `extend` metres past the path
    pieces: list[np.ndarray] = []
    for i, lid in enumerate(seq):
        c = cmap.lanes[lid].centerline
        if i + 1 < len(seq) and seq[i + 1] not in cmap.lanes[lid].successors:
            # lane change (or skipped lanelet): leave this lanelet at the projection of the change point
            k = int(np.argmin(np.linalg.norm(c - change_points[i + 1], axis=1)))
            c = c[: max(k, 1) + 1]
        if i > 0 and seq[i] not in cmap.lanes[seq[i - 1]].successors:
            k = int(np.argmin(np.linalg.norm(c - change_points[i], axis=1)))
            c = c[min(k, len(c) - 2) :]
        pieces.append(c)
    ahead = 0.0
    last = seq[-1]
    end_xy = path_xy[-1]
    visited = set(seq)
    while True:
        c = cmap.lanes[last].centerline
        k = int(np.argmin(np.linalg.norm(c - end_xy, axis=1)))
        ahead = float(_arclength(c[k:])[-1]) if ahead == 0.0 else ahead + float(_arclength(c)[-1])
        succ = [s for s in cmap.lanes[last].successors if s not in visited]
        if ahead >= extend or not succ:
            break
        d0 = c[-1] - c[-2]
        h0 = np.arctan2(d0[1], d0[0])

        def turn(s: int, h0: float = h0) -> float:
            cc = cmap.lanes[s].centerline
            d = cc[-1] - cc[0]
            return abs(float(_wrap(np.arctan2(d[1], d[0]) - h0)))

        last = min(succ, key=turn)
        seq.append(last)
        visited.add(last)
        pieces.append(cmap.lanes[last].centerline)
    line = np.vstack(pieces)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-3])
    return seq, line[keep]


def _command(route: np.ndarray, start_xy: np.ndarray, start_heading: float, lookahead: float = 40.0) -> str:
    """left / straight / right from the route's heading change over ``lookahead`` metres past the start."""
    s = _arclength(route)
    k0 = int(np.argmin(np.linalg.norm(route - start_xy, axis=1)))
    target = s[k0] + lookahead
    k1 = int(min(np.searchsorted(s, target), len(route) - 1))
    if k1 <= k0:
        return "straight"
    d = route[k1] - route[max(k1 - 1, 0)]
    change = float(_wrap(np.arctan2(d[1], d[0]) - start_heading))
    if change > np.radians(30):
        return "left"
    if change < -np.radians(30):
        return "right"
    return "straight"
