"""Recorded headings against the direction of travel: how far a file's recorded orientations disagree with the
motion of its own positions (:func:`heading_stats`), and headings derived from that motion (:func:`motion_headings`).

Some recordings carry orientations that are off their own positions' direction of travel by a constant angle: in
the A9 file (``DEU_A9-3_1_T-1``) the recorded heading of every moving car is 0.6 to 0.9 degrees (per-car medians)
left of the way the car moves, in 97 % of the states, on a straight motorway at 27 m/s. That is not sideslip: at
the box centre a vehicle's velocity turns from its heading by about ``atan(l * curvature)`` (l ~ 1.5 m from the
rear axle), so 0.73 degrees would take a 115 m radius, 6 m/s^2 of lateral acceleration at that speed, where the
cars' measured paths give 0.3 to 2.8 m/s^2 (95th percentiles, lane changes included) and the sign of the offset
does not follow the way they turn; and the cars do move along their lanelets (direction of travel minus lane
direction about 0), so the headings are off the road's direction too. It is a defect of the data (the
orientations are in a frame turned against the positions'). The scorer re-drives the human plan with an LQR
tracker that follows the plan's headings, so a biased heading steers the tracked human off its recorded path:
about 0.56 m in 4 s per degree at 27 m/s, which puts one of the seven A9 queries off the road.

``heading="motion"`` replaces every recorded heading by the direction of travel of the smoothed positions where
the vehicle moves and keeps the recorded one where it is slow or stands (blended continuously in between); a car
that moves backwards keeps facing the way it faces. Smoothing over :data:`SMOOTHING_WINDOW` (a local quadratic)
follows a 4 s lane change within 0.14 degrees. The direction of travel is that of the recorded position (the box
centre); in a tight turn it leads the body heading by the ``atan(l * curvature)`` above.

``"auto"`` does so only for a file whose :func:`heading_stats` bias (signed median of recorded heading minus
direction of travel over moving, nearly straight states) exceeds :data:`HEADING_BIAS_THRESHOLD` in magnitude;
``"recorded"`` keeps the file's headings. The threshold, 0.25 degrees: the recordings whose headings agree with
their positions measure 0.002 degrees or less (the NGSIM files, whose headings come from the positions); real
slip on a path of curvature under :data:`MEASURE_CURVATURE` is under 0.2 degrees; a 0.25 degree bias drifts the
tracked human by at most 0.14 m in 4 s at 27 m/s, well inside a lane, while the A9's 0.73 degrees is 3 times the
threshold. At least :data:`MIN_BIAS_SAMPLES` states must be measured: the median of n states whose headings
carry independent noise of sigma degrees varies by about 1.25 sigma / sqrt(n), under 0.2 degrees for a degree of
noise on 50 states.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

HEADING_MODES = ("recorded", "motion", "auto")
#: degrees: ``heading="auto"`` derives the headings from the motion of a file whose recorded headings are off the
#: direction of travel by more than this, on median over its moving, nearly straight states (see :func:`heading_stats`)
HEADING_BIAS_THRESHOLD = 0.25
#: ``heading="auto"`` needs this many measured states (moving, nearly straight) to decide; with fewer it keeps the
#: recorded headings
MIN_BIAS_SAMPLES = 50
#: m/s: states slower than this do not enter :func:`heading_stats`
MEASURE_SPEED = 2.0
#: 1/m: states whose path curvature exceeds this (a radius under 500 m) do not enter :func:`heading_stats`: in a
#: turn, the box centre's velocity turns from the heading by a real ``atan(l * curvature)``
MEASURE_CURVATURE = 0.002
#: m/s: :func:`motion_headings` keeps the recorded heading below the first speed, takes the direction of travel
#: above the second, and blends them (smoothstep in speed) in between
BLEND_SPEEDS = (1.0, 3.0)
#: seconds: window of the local quadratic fit (Savitzky-Golay) that smooths positions before differentiating
SMOOTHING_WINDOW = 1.0


def check_heading(heading: str) -> str:
    """``heading`` itself, or a ``ValueError`` naming the option and its allowed values."""
    if not isinstance(heading, str) or heading not in HEADING_MODES:
        raise ValueError(f"heading must be one of {list(HEADING_MODES)}, got {heading!r}")
    return heading


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def travel(times: np.ndarray, xy: np.ndarray, window: float = SMOOTHING_WINDOW) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity and path curvature of a track from its smoothed positions.

    Positions are fitted with local quadratics over ``window`` seconds (``scipy.signal.savgol_filter``: first and
    second derivatives) on a uniform clock (a track recorded at irregular times is interpolated onto its median
    step and back).

    :param times: (T,) seconds, increasing
    :param xy: (T, 2) positions
    :param window: seconds
    :return: velocity (T, 2) m/s, speed (T,) m/s, signed curvature (T,) 1/m (0 where the track stands)
    """
    times = np.asarray(times, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    n = len(times)
    if n < 2:
        return np.zeros((n, 2)), np.zeros(n), np.zeros(n)
    steps = np.diff(times)
    step = float(np.median(steps))
    uniform = np.allclose(steps, step, rtol=1e-3, atol=1e-6)
    grid = times if uniform else np.arange(times[0], times[-1] + 0.5 * step, step)
    pos = xy if uniform else np.column_stack([np.interp(grid, times, xy[:, k]) for k in range(2)])
    m = len(grid)
    length = min(round(window / step) // 2 * 2 + 1, m if m % 2 else m - 1)
    if length >= 3:
        vel = savgol_filter(pos, length, 2, deriv=1, delta=step, axis=0, mode="interp")
        acc = savgol_filter(pos, length, 2, deriv=2, delta=step, axis=0, mode="interp")
    else:  # two or three samples: plain differences
        vel = np.gradient(pos, grid, axis=0)
        acc = np.zeros_like(pos)
    if not uniform:
        vel = np.column_stack([np.interp(times, grid, vel[:, k]) for k in range(2)])
        acc = np.column_stack([np.interp(times, grid, acc[:, k]) for k in range(2)])
    speed = np.linalg.norm(vel, axis=1)
    cross = vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0]
    curvature = np.divide(cross, speed**3, out=np.zeros(n), where=speed > 1e-3)
    return vel, speed, curvature


def _direction(velocity: np.ndarray, recorded: np.ndarray) -> np.ndarray:
    """Direction of travel, turned by pi where the vehicle moves backwards (more than 90 degrees off its recorded
    heading), so that a reversing car keeps facing the way it faces."""
    direction = np.arctan2(velocity[:, 1], velocity[:, 0])
    backwards = np.abs(_wrap(direction - recorded)) > np.pi / 2
    return np.where(backwards, direction + np.pi, direction)


def motion_headings(times: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Headings from the direction of travel where the vehicle moves, the recorded ones where it is slow.

    :param times: (T,) seconds
    :param states: (T, >= 3) x, y, recorded heading (rad, unwrapped), ...
    :return: (T,) headings (rad, unwrapped): ``recorded + w * wrap(direction - recorded)`` with ``w`` the smoothstep
        of the smoothed speed from ``BLEND_SPEEDS[0]`` (0, the recorded heading) to ``BLEND_SPEEDS[1]`` (1, the
        direction of travel of the smoothed positions)
    """
    recorded = np.asarray(states[:, 2], dtype=np.float64)
    if len(recorded) < 2:
        return recorded.copy()
    velocity, speed, _ = travel(times, states[:, :2])
    lo, hi = BLEND_SPEEDS
    u = np.clip((speed - lo) / (hi - lo), 0.0, 1.0)
    weight = u * u * (3.0 - 2.0 * u)
    heading = recorded + weight * _wrap(_direction(velocity, recorded) - recorded)
    return np.unwrap(heading)


def heading_stats(tracks: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, float | int | None]:
    """How far recorded headings disagree with the direction of travel of the smoothed positions, over the states of
    moving vehicles (smoothed speed >= :data:`MEASURE_SPEED`) on nearly straight paths (``|curvature| <=``
    :data:`MEASURE_CURVATURE`), where a vehicle's heading and its direction of travel coincide.

    :param tracks: (times (T,) s, states (T, 4) x, y, recorded heading, speed) per vehicle
    :return: ``heading_bias_deg`` (signed median of recorded heading minus direction of travel: a file whose
        headings are turned against its positions has it far from 0, noise and real slip average out),
        ``heading_error_deg`` / ``heading_error_p95_deg`` (median / 95th percentile of its absolute value),
        ``heading_samples`` (states measured), ``heading_vehicles`` (vehicles they come from); the angles are None
        where nothing was measured
    """
    errors, vehicles = [], 0
    for times, states in tracks:
        if len(times) < 3:
            continue
        velocity, speed, curvature = travel(times, states[:, :2])
        keep = (speed >= MEASURE_SPEED) & (np.abs(curvature) <= MEASURE_CURVATURE)
        if not keep.any():
            continue
        vehicles += 1
        recorded = states[keep, 2]
        errors.append(_wrap(recorded - _direction(velocity[keep], recorded)))
    if not errors:
        return {"heading_bias_deg": None, "heading_error_deg": None, "heading_error_p95_deg": None,
                "heading_samples": 0, "heading_vehicles": 0}  # fmt: skip
    e = np.degrees(np.concatenate(errors))
    return {
        "heading_bias_deg": float(np.median(e)),
        "heading_error_deg": float(np.median(np.abs(e))),
        "heading_error_p95_deg": float(np.percentile(np.abs(e), 95)),
        "heading_samples": len(e),
        "heading_vehicles": vehicles,
    }


def use_motion(mode: str, stats: dict[str, float | int | None]) -> bool:
    """Whether ``heading=mode`` derives the headings from the motion, given the file's :func:`heading_stats`:
    always for "motion", never for "recorded", and for "auto" where at least :data:`MIN_BIAS_SAMPLES` states were
    measured and ``|heading_bias_deg| > HEADING_BIAS_THRESHOLD``."""
    if mode != "auto":
        return mode == "motion"
    bias = stats["heading_bias_deg"]
    return bias is not None and int(stats["heading_samples"] or 0) >= MIN_BIAS_SAMPLES and abs(bias) > HEADING_BIAS_THRESHOLD
