"""Background agents: non-reactive vehicles that follow their paths with the Intelligent Driver Model
(:func:`_simulate`), walking pedestrians and static objects, as (41, 4) box-centre states.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtw_drive.scenes.generator.suites import _Stream
from rtw_drive.scenes.roads import Polyline, _gradient
from rtw_drive.scenes.scene import (
    DT,
    LIGHT_GREEN,
    N_STATES,
)
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_LENGTH, EGO_REAR

_T = np.arange(N_STATES) * DT
_SUB = 4  #: agent IDM steps of 0.4 s, ballistic (exact constant acceleration) in between
_KMH = 1.0 / 3.6


@dataclass(slots=True)
class _Veh:
    """A non-reactive vehicle moving along ``path`` with IDM (internal)."""

    path: Polyline
    s: float
    v: float
    vdes: float
    length: float
    width: float
    group: int  # vehicles of one group share the path start: leaders are assigned within a group
    T: float = 1.5
    amax: float = 1.5
    b: float = 2.0
    smin: float = 2.0
    stop_s: float = np.inf
    light: np.ndarray | None = None
    script: np.ndarray | None = None  # (41,) acceleration cap, NaN where free
    lat: float | np.ndarray | None = None  # lateral offset (left positive): constant or (41,)
    release_s: float = np.inf  # a follower stops following once this vehicle passes release_s
    kind: str = "vehicle"
    subtype: str | None = None
    follows_ego: bool = False


def _vehicle_size(rng: _Stream, highway: bool) -> tuple[float, float, str]:
    """Passenger cars, SUVs / vans and (on highways) trucks, sizes of the European / US fleet."""
    u = rng.random()
    p_truck = 0.10 if highway else 0.03
    if u < p_truck:
        return float(rng.uniform(8.0, 12.0)), float(rng.uniform(2.45, 2.55)), "truck"
    if u < p_truck + 0.30:
        return float(rng.uniform(4.7, 5.3)), float(rng.uniform(1.85, 2.05)), "suv"
    return float(rng.uniform(4.0, 4.9)), float(rng.uniform(1.70, 1.90)), "car"


def _idm_params(rng: _Stream, hard: bool) -> dict[str, float]:
    """IDM parameters of a background vehicle (Treiber & Kesting's urban / highway ranges)."""
    return {
        "T": rng.uniform(0.9, 1.6) if hard else rng.uniform(1.1, 2.2),
        "amax": rng.uniform(1.0, 2.0),
        "b": rng.uniform(1.8, 2.8),
        "smin": rng.uniform(1.5, 2.5),
    }


def _leaders(vehs: list[_Veh], ego_group: int | None, ego_s0: float) -> tuple[list[int], list[bool]]:
    """Leader index per vehicle (the next one ahead in its group, -1 if none) and who follows the ego."""
    n = len(vehs)
    order = sorted(range(n), key=lambda i: (vehs[i].group, -vehs[i].s))
    leader = [-1] * n
    for r in range(1, n):
        i, j = order[r], order[r - 1]
        if vehs[i].group == vehs[j].group:
            leader[i] = j
    follow_ego = [False] * n
    if ego_group is not None:
        for i in range(n):
            if vehs[i].group == ego_group and vehs[i].s < ego_s0 and (leader[i] < 0 or vehs[leader[i]].s > ego_s0):
                leader[i], follow_ego[i] = -1, True
    return leader, follow_ego


def _expand_steps() -> tuple[np.ndarray, np.ndarray]:
    """Ballistic step index and time into the step of each 10 Hz state."""
    tau = (np.arange(N_STATES) % _SUB) * DT
    kk = np.arange(N_STATES) // _SUB
    kk[-1], tau[-1] = (N_STATES - 1) // _SUB, 0.0
    return kk, tau[:, None]


_EXP_KK, _EXP_TAU = _expand_steps()
_EXP_TAU2 = _EXP_TAU**2


def _expand(vehs: list[_Veh], S: np.ndarray, V: np.ndarray, A: np.ndarray) -> np.ndarray:
    """(n, 41, 4) box-centre states from the ballistic steps (exact constant acceleration in between)."""
    n = len(vehs)
    # exact states at 10 Hz within each ballistic step
    kk, tau, tau2 = _EXP_KK, _EXP_TAU, _EXP_TAU2
    Ak = A[kk]
    Vk = V[kk]
    Sf = S[kk] + Vk * tau + 0.5 * Ak * tau2
    Vf = np.maximum(Vk + Ak * tau, 0.0)
    out = np.empty((n, N_STATES, 4))
    # one interpolation per path (vehicles of a lane share its polyline), one lateral offset for all
    by_path: dict[int, list[int]] = {}
    lat_all = np.empty((n, N_STATES))
    steer: list[int] = []  # vehicles whose lateral offset changes: their heading follows it
    for i, x in enumerate(vehs):
        by_path.setdefault(id(x.path), []).append(i)
        lat = x.lat
        if isinstance(lat, np.ndarray):
            lat_all[i] = lat
            if lat[0] != lat[-1]:
                steer.append(i)
        else:
            lat_all[i] = lat if isinstance(lat, float) else 0.0
    SfT = Sf.T
    if len(by_path) == 1:
        px, py, ph = vehs[0].path.interp(SfT)
    else:
        px, py, ph = (np.empty((n, N_STATES)) for _ in range(3))
        for idx in by_path.values():
            # consecutive vehicles (the usual case): a slice, not a fancy index
            sel = slice(idx[0], idx[-1] + 1) if idx[-1] - idx[0] + 1 == len(idx) else idx
            px[sel], py[sel], ph[sel] = vehs[idx[0]].path.interp(SfT[sel])
    out[:, :, 0] = px - np.sin(ph) * lat_all
    out[:, :, 1] = py + np.cos(ph) * lat_all
    out[:, :, 2] = ph
    out[:, :, 3] = Vf.T
    for i in steer:
        out[i, :, 2] += np.arctan2(_gradient(vehs[i].lat, DT), np.maximum(Vf[:, i], 0.5))
    return out


def _simulate(
    vehs: list[_Veh], ego_s: np.ndarray | None = None, ego_group: int | None = None, ego_s0: float = 0.0
) -> np.ndarray:
    """IDM over the 4 s (ballistic updates every 0.4 s, exact at 10 Hz); returns (n, 41, 4) box-centre states.

    Leaders: within each group, the next vehicle ahead at t = 0 (the ego, when ``ego_s`` is given and
    the group is ``ego_group``: followers of the ego follow the human trajectory). A vehicle whose light
    is not green stops at ``stop_s`` unless it could not stop there at 3.5 m/s^2 (then it goes on).
    The loop is plain Python: scenes hold a handful of vehicles, for which it beats numpy.
    """
    n = len(vehs)
    if n == 0:
        return np.zeros((0, N_STATES, 4))
    sub = _SUB
    s = [x.s for x in vehs]
    v = [x.v for x in vehs]
    leader, follow_ego = _leaders(vehs, ego_group if ego_s is not None else None, ego_s0)
    ego_c = ego_v = None
    if ego_s is not None:
        ego_c = (ego_s + 0.5 * (EGO_FRONT - EGO_REAR)).tolist()
        ego_v = (_gradient(ego_s) / DT).tolist()
    lights = [None if x.light is None else x.light[::sub].tolist() for x in vehs]
    scripts = [None if x.script is None else x.script[::sub].tolist() for x in vehs]
    committed = [False] * n
    n_big = (N_STATES - 1) // sub
    dt = DT * sub
    S_rows: list[list[float]] = []
    V_rows: list[list[float]] = []
    A_rows: list[list[float]] = []
    # per-vehicle constants as plain lists (attribute look-ups dominate otherwise)
    hl = [0.5 * x.length for x in vehs]
    rel = [x.release_s for x in vehs]
    stp = [x.stop_s for x in vehs]
    par = [(x.smin, x.T, 1.0 / (2.0 * (x.amax * x.b) ** 0.5), x.amax, 1.0 / (x.vdes if x.vdes > 1.0 else 1.0)) for x in vehs]
    consts = list(zip(range(n), leader, follow_ego, lights, scripts, hl, stp, par, strict=True))
    inf = np.inf
    half_ego = 0.5 * EGO_LENGTH
    for k in range(n_big):
        S_rows.append(s)
        V_rows.append(v)
        acc = [0.0] * n
        for i, j, fe, lt, sc, hli, stp_i, (smin, th, isq, amax, ivd) in consts:
            vi, si = v[i], s[i]
            gap, vl = inf, 0.0
            if j >= 0 and s[j] < rel[j]:
                gap, vl = s[j] - si - hli - hl[j], v[j]
            elif fe:
                gap, vl = ego_c[k * sub] - si - half_ego - hli, ego_v[k * sub]
            if lt is not None and lt[k] != LIGHT_GREEN and not committed[i]:
                sg = stp_i - si - hli
                if sg > -0.5:
                    if vi * vi > 7.0 * (sg if sg > 0.01 else 0.01):
                        committed[i] = True  # too late to stop comfortably: go on
                    elif sg + 1.0 < gap:
                        gap, vl = sg + 1.0, 0.0
            r = vi * ivd
            a = amax * (1.0 - r * r * r * r)
            if gap < inf:
                dyn = vi * th + vi * (vi - vl) * isq
                s_star = smin + (dyn if dyn > 0.0 else 0.0)
                q = s_star / (gap if gap > 0.2 else 0.2)
                a -= amax * q * q
            if sc is not None:
                c = sc[k]
                if c == c and c < a:
                    a = c
            if a < -6.0:
                a = -6.0
            elif a > amax:
                a = amax
            if a < 0.0 and vi + a * dt < 0.0:
                a = -vi / dt  # stop exactly at the end of the step
            acc[i] = a
        A_rows.append(acc)
        # ballistic step of all vehicles (new lists: the rows above keep the old ones)
        s = [si + (vi * dt + 0.5 * ai * dt * dt) for si, vi, ai in zip(s, v, acc, strict=True)]
        v = [vn if vn > 0.0 else 0.0 for vn in [vi + ai * dt for vi, ai in zip(v, acc, strict=True)]]
    S_rows.append(s)
    V_rows.append(v)
    A_rows.append([0.0] * n)
    return _expand(vehs, np.array(S_rows), np.array(V_rows), np.array(A_rows))


def _walker(x0: float, y0: float, heading: float, speed: float, t_start: float, t_end: float = 99.0) -> np.ndarray:
    """(41, 4) states of a pedestrian walking straight at ``speed`` between ``t_start`` and ``t_end``."""
    t = np.clip(_T, t_start, t_end) - t_start
    moving = (_T >= t_start) & (_T < t_end)
    out = np.empty((N_STATES, 4))
    out[:, 0] = x0 + np.cos(heading) * speed * t
    out[:, 1] = y0 + np.sin(heading) * speed * t
    out[:, 2] = heading
    out[:, 3] = np.where(moving, speed, 0.0)
    return out


def _static(x: float, y: float, h: float) -> np.ndarray:
    out = np.empty((N_STATES, 4))
    out[:] = (x, y, h, 0.0)
    return out
