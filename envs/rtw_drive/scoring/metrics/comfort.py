"""C (comfort, NAVSIM v1.1), C2 (the comfort test of NAVSIM v2 and nuPlan) and HC (history comfort), docs/scoring.md
section 3.

Six signals are filtered from the tracked states and checked against strict bounds at every step: longitudinal
acceleration in (-4.05, 2.40) m/s^2, |lateral acceleration| < 4.89 m/s^2, |jerk| < 8.37 m/s^3 (derivative of
the acceleration magnitude), |longitudinal jerk| < 4.13 m/s^3, |yaw rate| < 0.95 rad/s and |yaw acceleration|
< 1.93 rad/s^2. Filters are Savitzky-Golay (scipy, "interp" edges, 0.1 s spacing; a window longer than the
sequence is cut to its length); every filtered signal is rounded to 8 decimals.

The two tests differ in their windows and in where the longitudinal acceleration is taken:

============================  ============================  ===============================================
signal                        C (v1.1)                      C2 (v2 / nuPlan)
============================  ============================  ===============================================
longitudinal acceleration     a_x, window = whole sequence  a_x + 1.461 (w^2 + w') (box centre), window 8
lateral acceleration          a_y, window = whole sequence  a_y, window 8
jerk                          d/dt of S8(|(a_x, a_y)|),     d/dt of S8(|(a_x, a_y)|), window 15
                              window = whole sequence
longitudinal jerk             d/dt of S8(a_x), whole seq.   d/dt of the C2 longitudinal acceleration, 15
yaw rate / yaw acceleration   1st / 2nd derivative of the unwrapped heading, window 5, order 2 / 3 (both)
============================  ============================  ===============================================

(S8: the window-8 order-2 smoothing, rounded.) w and w' are the yaw-rate and yaw-acceleration states. The
kinematic bicycle keeps the lateral acceleration at 0, so ``lat_accel`` may be passed as ``None``.

HC runs C2 on 55 states: 14 past states (:func:`history_signals`) followed by the 41 tracked ones.

Every filter is linear, so each is one cached (T, T) matrix applied to all plans at once (numpy), or plan by plan
in one compiled pass over all filters and checks (:mod:`rtw_drive.scoring.kernels`; the products sum in another
order than BLAS, which the rounding to 8 decimals absorbs but at a rounding boundary).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.signal import savgol_filter

from rtw_drive.scoring import kernels
from rtw_drive.scoring.rowwise import rows_matmul

DT = 0.1
MIN_LON_ACCEL, MAX_LON_ACCEL = -4.05, 2.40
MAX_LAT_ACCEL = 4.89
MAX_JERK = 8.37
MAX_LON_JERK = 4.13
MAX_YAW_RATE = 0.95
MAX_YAW_ACCEL = 1.93
ACCEL_WINDOW, JERK_WINDOW, YAW_WINDOW = 8, 15, 5
#: Rear axle to box centre (m): where C2 takes the longitudinal acceleration.
CENTER_OFFSET = 1.461
DECIMALS = 8
#: NAVSIM's order of the six checks.
FLAG_NAMES = ("lon_accel", "lat_accel", "jerk", "lon_jerk", "yaw_accel", "yaw_rate")
#: Past states HC prepends: t = -1.5, -1.4, ..., -0.2 s.
N_HISTORY = 14
_KNOTS = (0, 5, 10, 15)  # rows of the (16, 3) past poses at -1.5, -1.0, -0.5, 0 s


@lru_cache(maxsize=64)
def savgol_matrix(n: int, window: int, poly: int, deriv: int = 0) -> np.ndarray:
    """(n, n) matrix M with savgol_filter(y, min(window, n), poly, deriv) = y @ M.T along the last axis."""
    window = min(window, n)
    if poly >= window:
        raise ValueError(f"savgol: polynomial order {poly} needs a window longer than {window}")
    return savgol_filter(np.eye(n), window, poly, deriv=deriv, delta=DT, axis=0)


def savgol_rounded(y: np.ndarray, window: int, poly: int, deriv: int = 0) -> np.ndarray:
    """The Savitzky-Golay filter of (..., T) signals along the last axis (:func:`savgol_matrix`), rounded to 8
    decimals, each row's product on its own."""
    return np.round(rows_matmul(y, savgol_matrix(y.shape[-1], window, poly, deriv).T), DECIMALS)


def unwrap(heading: np.ndarray) -> np.ndarray:
    """Phase-unwrap headings along the last axis (successive differences wrapped to [-pi, pi))."""
    d = np.diff(heading, axis=-1)
    d = d - 2.0 * np.pi * np.floor((d + np.pi) / (2.0 * np.pi))
    return np.concatenate([heading[..., :1], heading[..., :1] + np.cumsum(d, axis=-1)], axis=-1)


def _yaw_signals(heading: np.ndarray) -> dict[str, np.ndarray]:
    h = unwrap(heading)
    return {"yaw_rate": savgol_rounded(h, YAW_WINDOW, 2, 1), "yaw_accel": savgol_rounded(h, YAW_WINDOW, 3, 2)}


def comfort_signals(lon_accel: np.ndarray, lat_accel: np.ndarray | None, heading: np.ndarray) -> dict[str, np.ndarray]:
    """The six filtered signals of C (NAVSIM v1.1), each (N, T), from (N, T) rear-axle accelerations and headings."""
    n = lon_accel.shape[-1]
    mag = np.abs(lon_accel) if lat_accel is None else np.hypot(lon_accel, lat_accel)
    out = {
        "lon_accel": savgol_rounded(lon_accel, n, 2),
        "lat_accel": np.zeros_like(lon_accel) if lat_accel is None else savgol_rounded(lat_accel, n, 2),
        "jerk": savgol_rounded(savgol_rounded(mag, ACCEL_WINDOW, 2), n, 2, 1),
        "lon_jerk": savgol_rounded(savgol_rounded(lon_accel, ACCEL_WINDOW, 2), n, 2, 1),
    }
    out.update(_yaw_signals(heading))
    return out


def comfort_signals_v2(
    lon_accel: np.ndarray,
    lat_accel: np.ndarray | None,
    heading: np.ndarray,
    yaw_rate: np.ndarray,
    yaw_accel: np.ndarray,
) -> dict[str, np.ndarray]:
    """The six filtered signals of C2 (NAVSIM v2 / nuPlan), each (N, T); ``yaw_rate`` and ``yaw_accel`` are the
    states the longitudinal acceleration is moved to the box centre with."""
    mag = np.abs(lon_accel) if lat_accel is None else np.hypot(lon_accel, lat_accel)
    lon_c = savgol_rounded(lon_accel + CENTER_OFFSET * (yaw_rate**2 + yaw_accel), ACCEL_WINDOW, 2)
    out = {
        "lon_accel": lon_c,
        "lat_accel": np.zeros_like(lon_accel) if lat_accel is None else savgol_rounded(lat_accel, ACCEL_WINDOW, 2),
        "jerk": savgol_rounded(savgol_rounded(mag, ACCEL_WINDOW, 2), JERK_WINDOW, 2, 1),
        "lon_jerk": savgol_rounded(lon_c, JERK_WINDOW, 2, 1),
    }
    out.update(_yaw_signals(heading))
    return out


@lru_cache(maxsize=64)
def _stacked_matrix(n: int, specs: tuple[tuple[int, int, int], ...]) -> np.ndarray:
    return np.concatenate([savgol_matrix(n, *s).T for s in specs], axis=1)


def _filt_many(y: np.ndarray, *specs: tuple[int, int, int]) -> list[np.ndarray]:
    """Several rounded filters ``(window, order, derivative)`` of the same (N, T) signal in one product."""
    n = y.shape[-1]
    out = np.round(rows_matmul(y, _stacked_matrix(n, specs)), DECIMALS)
    return [out[..., j * n : (j + 1) * n] for j in range(len(specs))]


def comfort_both(
    lon_accel: np.ndarray, heading: np.ndarray, yaw_rate: np.ndarray, yaw_accel: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) C and C2 of tracked states (lateral acceleration 0), sharing the filters the two tests have in common;
    the same values as :func:`comfort_signals` and :func:`comfort_signals_v2` give."""
    n = lon_accel.shape[-1]
    if kernels.backend() == "numba" and lon_accel.ndim == 2 and n >= 2:
        return _comfort_compiled(lon_accel, heading, yaw_rate, yaw_accel, True)
    yaw_r, yaw_a = _filt_many(unwrap(heading), (YAW_WINDOW, 2, 1), (YAW_WINDOW, 3, 2))
    lon_n, lon_8 = _filt_many(lon_accel, (n, 2, 0), (ACCEL_WINDOW, 2, 0))
    (mag_8,) = _filt_many(np.abs(lon_accel), (ACCEL_WINDOW, 2, 0))
    jerk_n, jerk_15 = _filt_many(mag_8, (n, 2, 1), (JERK_WINDOW, 2, 1))
    (lon_jerk_n,) = _filt_many(lon_8, (n, 2, 1))
    (lon_c,) = _filt_many(lon_accel + CENTER_OFFSET * (yaw_rate**2 + yaw_accel), (ACCEL_WINDOW, 2, 0))
    (lon_jerk_c,) = _filt_many(lon_c, (JERK_WINDOW, 2, 1))
    zeros = np.zeros_like(lon_accel)
    shared = {"lat_accel": zeros, "yaw_rate": yaw_r, "yaw_accel": yaw_a}
    c1 = is_comfortable({"lon_accel": lon_n, "jerk": jerk_n, "lon_jerk": lon_jerk_n, **shared})
    c2 = is_comfortable({"lon_accel": lon_c, "jerk": jerk_15, "lon_jerk": lon_jerk_c, **shared})
    return c1, c2


def comfort_flags(signals: dict[str, np.ndarray]) -> np.ndarray:
    """(N, 6) bool: each check holds at every step, in NAVSIM's order (:data:`FLAG_NAMES`)."""
    checks = {
        "lon_accel": (signals["lon_accel"] > MIN_LON_ACCEL) & (signals["lon_accel"] < MAX_LON_ACCEL),
        "lat_accel": np.abs(signals["lat_accel"]) < MAX_LAT_ACCEL,
        "jerk": np.abs(signals["jerk"]) < MAX_JERK,
        "lon_jerk": np.abs(signals["lon_jerk"]) < MAX_LON_JERK,
        "yaw_accel": np.abs(signals["yaw_accel"]) < MAX_YAW_ACCEL,
        "yaw_rate": np.abs(signals["yaw_rate"]) < MAX_YAW_RATE,
    }
    return np.stack([np.all(checks[k], axis=-1) for k in FLAG_NAMES], axis=-1)


def is_comfortable(signals: dict[str, np.ndarray]) -> np.ndarray:
    """(N,) bool: every step within all six bounds (strict); the six checks of :func:`comfort_flags` combined step
    by step before the one reduction over the steps."""
    lon = signals["lon_accel"]
    ok = (lon > MIN_LON_ACCEL) & (lon < MAX_LON_ACCEL)
    for key, bound in (("lat_accel", MAX_LAT_ACCEL), ("jerk", MAX_JERK), ("lon_jerk", MAX_LON_JERK),
                       ("yaw_accel", MAX_YAW_ACCEL), ("yaw_rate", MAX_YAW_RATE)):  # fmt: skip
        ok &= np.abs(signals[key]) < bound
    return ok.all(axis=-1)


def comfort(lon_accel: np.ndarray, lat_accel: np.ndarray | None, heading: np.ndarray) -> np.ndarray:
    """C per plan (1.0 / 0.0)."""
    return is_comfortable(comfort_signals(lon_accel, lat_accel, heading)).astype(np.float64)


def past_kinematics(
    past_poses: np.ndarray, speed0: float, accel0: float, speeds: np.ndarray | None = None, accels: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed, acceleration and yaw rate at each of the 16 past poses (t = -1.5 ... 0 s, the last one the ego's own
    speed and acceleration): speed = displacement to the next pose projected on the heading / 0.1 s, acceleration
    = next speed minus this one / 0.1 s, yaw rate = heading change to the next pose / 0.1 s (0 at t = 0).
    Recorded ``speeds`` / ``accels`` (16,), where given, are used instead of the first two."""
    past_poses = np.asarray(past_poses, dtype=np.float64)
    d = np.diff(past_poses, axis=0)
    h = past_poses[:-1, 2]
    speed = np.append((d[:, 0] * np.cos(h) + d[:, 1] * np.sin(h)) / DT, speed0)
    if speeds is not None:
        speed = np.asarray(speeds, dtype=np.float64)
    accel = np.append(np.diff(speed) / DT, accel0) if accels is None else np.asarray(accels, dtype=np.float64)
    yaw_rate = np.append(np.diff(unwrap(past_poses[:, 2])) / DT, 0.0)
    return speed, accel, yaw_rate


def history_signals(
    past_poses: np.ndarray, speed0: float, accel0: float, speeds: np.ndarray | None = None, accels: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The longitudinal acceleration and heading of HC's 14 past states (t = -1.5 ... -0.2 s).

    As NAVSIM: its 2 Hz ego states (rows 0, 5, 10, 15 of the past poses: -1.5, -1.0, -0.5, 0 s) interpolated
    linearly at 0.1 s (heading along the shorter arc); t = -0.1 s is not sampled. Their yaw rate, yaw
    acceleration and lateral acceleration are 0. Recorded ``speeds`` / ``accels`` as in :func:`past_kinematics`.
    """
    _, accel, _ = past_kinematics(past_poses, speed0, accel0, speeds, accels)
    knots = np.asarray(_KNOTS)
    knot_t = knots * DT - 1.5
    t = np.arange(N_HISTORY) * DT - 1.5
    heading = unwrap(np.asarray(past_poses, dtype=np.float64)[knots, 2])
    return np.interp(t, knot_t, accel[knots]), np.interp(t, knot_t, heading)


def history_comfort(
    past_lon: np.ndarray, past_heading: np.ndarray, lon: np.ndarray, heading: np.ndarray, yaw_rate: np.ndarray,
    yaw_accel: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """HC per plan (1.0 / 0.0): C2 on the (N, 14) past signals followed by the (N, 41) tracked ones."""
    if past_lon.shape[-1] == 0:
        return np.ones(lon.shape[0])
    zeros = np.zeros_like(past_lon)
    lon_all = np.concatenate([past_lon, lon], axis=-1)
    heading_all = np.concatenate([past_heading, heading], axis=-1)
    yaw_rate_all = np.concatenate([zeros, yaw_rate], axis=-1)
    yaw_accel_all = np.concatenate([zeros, yaw_accel], axis=-1)
    if kernels.backend() == "numba" and lon_all.ndim == 2:
        return _comfort_compiled(lon_all, heading_all, yaw_rate_all, yaw_accel_all, False)[1].astype(np.float64)
    # the signals of comfort_signals_v2 (no lateral acceleration), the two yaw filters in one product
    (lon_c,) = _filt_many(lon_all + CENTER_OFFSET * (yaw_rate_all**2 + yaw_accel_all), (ACCEL_WINDOW, 2, 0))
    (mag_8,) = _filt_many(np.abs(lon_all), (ACCEL_WINDOW, 2, 0))
    (jerk,) = _filt_many(mag_8, (JERK_WINDOW, 2, 1))
    (lon_jerk,) = _filt_many(lon_c, (JERK_WINDOW, 2, 1))
    yaw_r, yaw_a = _filt_many(unwrap(heading_all), (YAW_WINDOW, 2, 1), (YAW_WINDOW, 3, 2))
    sig = {"lon_accel": lon_c, "lat_accel": np.zeros_like(lon_all), "jerk": jerk, "lon_jerk": lon_jerk,
           "yaw_rate": yaw_r, "yaw_accel": yaw_a}  # fmt: skip
    return is_comfortable(sig).astype(np.float64)


@lru_cache(maxsize=8)
def _kernel_matrices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(4, n, n) transposed windowed filters of the kernel (yaw rate, yaw acceleration, window-8 smoothing, window-15
    derivative) and (4, n, 2) the range of output steps each input step reaches (a Savitzky-Golay filter's nonzeros
    in a column are contiguous: the window's reach, and the edge rows). The whole-sequence filters go through
    :func:`_whole_sequence_factors`."""
    specs = ((YAW_WINDOW, 2, 1), (YAW_WINDOW, 3, 2), (ACCEL_WINDOW, 2, 0), (JERK_WINDOW, 2, 1))
    mats = np.ascontiguousarray(np.stack([savgol_matrix(n, *spec).T for spec in specs]))
    reach = np.zeros((len(specs), n, 2), dtype=np.int64)
    for f, m in enumerate(mats):
        for j in range(n):
            nz = np.flatnonzero(m[j])
            if len(nz):  # (zeros inside the range, if any, add exact zeros)
                reach[f, j] = nz[0], nz[-1] + 1
    return mats, reach


@lru_cache(maxsize=8)
def _whole_sequence_factors(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The whole-sequence filters (window = n, order 2: the quadratic fitted to all n steps, or its derivative)
    have rank <= 3: (2, n, 3) and (2, 3, n) factors U, W with y @ M.T = (y @ W.T) @ U.T to ~1e-16 (truncated SVD),
    36 products per step instead of n."""
    us, ws = np.zeros((2, n, 3)), np.zeros((2, 3, n))
    for f, deriv in enumerate((0, 1)):
        u, sv, vt = np.linalg.svd(savgol_matrix(n, n, 2, deriv))
        r = min(3, int((sv > 1e-12 * sv[0]).sum()))
        us[f, :, :r] = u[:, :r] * sv[:r]
        ws[f, :r] = vt[:r]
    return us, ws


def _comfort_compiled(lon, heading, yaw_rate, yaw_accel, with_c1: bool) -> tuple[np.ndarray, np.ndarray]:
    n, t = lon.shape
    c1, c2 = np.ones(n, dtype=bool), np.ones(n, dtype=bool)
    args = (np.ascontiguousarray(a, dtype=np.float64) for a in (lon, heading, yaw_rate, yaw_accel))
    _comfort_kernel(*args, *_kernel_matrices(t), *_whole_sequence_factors(t), with_c1, np.empty((7, t)), c1, c2)
    return c1, c2


_K_SCALE = 10.0**DECIMALS
_k_wrap = kernels.wrap_angle


@kernels.jit
def _k_filter(m, reach, y, out):  # pragma: no cover - compiled
    """out = round(y @ m, 8) for one (T,) signal and a (T, T) transposed filter, each output summed over y's steps
    in order (the products with the filter's zeros, outside ``reach``, skipped: they add exact zeros)."""
    t = y.shape[0]
    for i in range(t):
        out[i] = 0.0
    for j in range(t):
        yj = y[j]
        for i in range(reach[j, 0], reach[j, 1]):
            out[i] += yj * m[j, i]
    for i in range(t):
        out[i] = np.rint(out[i] * _K_SCALE) / _K_SCALE


@kernels.jit
def _k_lowrank(u, w, y, out):  # pragma: no cover - compiled
    """out = round(y @ (u @ w).T, 8) through the (3,) coefficients ``w @ y``."""
    t = y.shape[0]
    c0 = c1 = c2 = 0.0
    for j in range(t):
        c0 += w[0, j] * y[j]
        c1 += w[1, j] * y[j]
        c2 += w[2, j] * y[j]
    for i in range(t):
        out[i] = np.rint((u[i, 0] * c0 + u[i, 1] * c1 + u[i, 2] * c2) * _K_SCALE) / _K_SCALE


@kernels.jit
def _k_within(sig, bound):  # pragma: no cover - compiled
    for i in range(sig.shape[0]):
        if not abs(sig[i]) < bound:
            return False
    return True


@kernels.jit
def _k_lon_ok(sig):  # pragma: no cover - compiled
    for i in range(sig.shape[0]):
        if not (sig[i] > MIN_LON_ACCEL and sig[i] < MAX_LON_ACCEL):
            return False
    return True


@kernels.jit
def _comfort_kernel(lon, heading, yaw_rate, yaw_accel, mats, reach, low_u, low_w, with_c1, work, c1, c2):  # pragma: no cover
    """C (if ``with_c1``) and C2 of each plan, :func:`comfort_both`'s filters and checks plan by plan (``work``: a
    (7, T) scratch; the kernel allocates nothing)."""
    n, t = lon.shape
    h, x, yaw_r, yaw_a, f1, f2, f3 = work[0], work[1], work[2], work[3], work[4], work[5], work[6]
    for p in range(n):
        # unwrap (as :func:`unwrap`: the first heading plus the running sum of the wrapped differences)
        h[0] = heading[p, 0]
        run = 0.0
        for j in range(1, t):
            d = _k_wrap(heading[p, j] - heading[p, j - 1])
            run = d if j == 1 else run + d
            h[j] = heading[p, 0] + run
        _k_filter(mats[0], reach[0], h, yaw_r)
        _k_filter(mats[1], reach[1], h, yaw_a)
        shared = _k_within(yaw_r, MAX_YAW_RATE) and _k_within(yaw_a, MAX_YAW_ACCEL)
        if not shared:
            c1[p] = False
            c2[p] = False
            continue
        lon_p = lon[p]
        if with_c1:
            _k_lowrank(low_u[0], low_w[0], lon_p, f1)  # lon accel, whole sequence
            ok = _k_lon_ok(f1)
            if ok:
                _k_filter(mats[2], reach[2], lon_p, f2)  # window 8
                _k_lowrank(low_u[1], low_w[1], f2, f3)  # its derivative (whole sequence): longitudinal jerk
                ok = _k_within(f3, MAX_LON_JERK)
            if ok:
                for j in range(t):
                    x[j] = abs(lon_p[j])
                _k_filter(mats[2], reach[2], x, f2)
                _k_lowrank(low_u[1], low_w[1], f2, f3)  # jerk
                ok = _k_within(f3, MAX_JERK)
            c1[p] = ok
        for j in range(t):
            x[j] = lon_p[j] + CENTER_OFFSET * (yaw_rate[p, j] * yaw_rate[p, j] + yaw_accel[p, j])
        _k_filter(mats[2], reach[2], x, f1)  # C2's longitudinal acceleration at the box centre
        ok = _k_lon_ok(f1)
        if ok:
            _k_filter(mats[3], reach[3], f1, f3)
            ok = _k_within(f3, MAX_LON_JERK)
        if ok:
            for j in range(t):
                x[j] = abs(lon_p[j])
            _k_filter(mats[2], reach[2], x, f2)
            _k_filter(mats[3], reach[3], f2, f3)
            ok = _k_within(f3, MAX_JERK)
        c2[p] = ok
