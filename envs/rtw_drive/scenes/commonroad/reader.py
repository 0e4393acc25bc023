"""Reading CommonRoad files: the scenario (through commonroad-io, quietly), obstacle sizes and tracks (with
a raw-XML fallback for the uncertain states the reader drops), their resampling to 10 Hz, and the check that
recorded positions and velocities agree under the declared time step (:func:`check_time_step`).
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon


class CommonRoadImportError(ValueError):
    """A CommonRoad file could not be turned into scenes; the message names the file and the reason."""


def _require_commonroad() -> Any:
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "rtw_drive.load_commonroad needs the optional dependency commonroad-io: pip install 'sb3-rtw[commonroad]'"
        ) from exc
    return CommonRoadFileReader


def _read(path: Path) -> Any:
    reader_cls = _require_commonroad()
    # commonroad-io logs a deprecation note per old-format intersection reference; keep the user's console clean.
    reader_logger = logging.getLogger("commonroad")
    level = reader_logger.level
    try:
        reader_logger.setLevel(logging.ERROR)
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scenario, _ = reader_cls(str(path)).open()
    except Exception as exc:  # the reader raises many types (lxml, KeyError, AttributeError, ...)
        raise CommonRoadImportError(f"{path}: not a readable CommonRoad scenario ({type(exc).__name__}: {exc})") from exc
    finally:
        reader_logger.setLevel(level)
    return scenario


def _shape_size(shape: Any) -> tuple[float, float]:
    name = type(shape).__name__
    if hasattr(shape, "length") and hasattr(shape, "width"):
        return float(shape.length), float(shape.width)
    if hasattr(shape, "radius"):
        return 2.0 * float(shape.radius), 2.0 * float(shape.radius)
    if hasattr(shape, "vertices"):
        rect = shapely.minimum_rotated_rectangle(Polygon(np.asarray(shape.vertices)))
        xy = np.asarray(rect.exterior.coords)[:4]
        sides = np.linalg.norm(np.diff(np.vstack([xy, xy[:1]]), axis=0), axis=1)
        return float(max(sides[0], sides[1])), float(max(min(sides[0], sides[1]), 0.1))
    raise CommonRoadImportError(f"unsupported obstacle shape {name}")


def _scalar(value: Any) -> float | None:
    """An exact value, or the midpoint of an uncertain one (CommonRoad 2018b files store intervals)."""
    if value is None:
        return None
    if hasattr(value, "start") and hasattr(value, "end"):
        return 0.5 * (float(value.start) + float(value.end))
    return float(value)


def _point(value: Any) -> np.ndarray | None:
    """A position: exact point, or the centre of an uncertain shape (rectangle, circle, polygon)."""
    if value is None:
        return None
    for name in ("center", "rect_center"):
        c = getattr(value, name, None)
        if c is not None:
            return np.array([c.x, c.y], dtype=np.float64) if hasattr(c, "x") else np.asarray(c, dtype=np.float64)
    if hasattr(value, "vertices") and not isinstance(value, np.ndarray):
        return np.asarray(value.vertices, dtype=np.float64).mean(axis=0)
    return np.asarray(value, dtype=np.float64)


def _xml_states(path: Path) -> dict[int, list[tuple[float, float, float, float, float]]]:
    """Obstacle states (time step, x, y, heading, speed) read straight from the XML.

    Used where commonroad-io drops trajectory states it cannot type (uncertain states of the 2018b format).
    """
    from lxml import etree

    def num(node: Any, tag: str) -> float | None:
        el = node.find(tag)
        if el is None:
            return None
        exact = el.find("exact")
        if exact is not None:
            return float(exact.text)
        lo, hi = el.find("intervalStart"), el.find("intervalEnd")
        if lo is not None and hi is not None:
            return 0.5 * (float(lo.text) + float(hi.text))
        return None

    def pos(node: Any) -> tuple[float, float] | None:
        el = node.find("position")
        if el is None:
            return None
        pt = el.find("point")
        if pt is None:
            pt = el.find(".//center")
        if pt is None:
            return None
        return float(pt.find("x").text), float(pt.find("y").text)

    out: dict[int, list[tuple[float, float, float, float, float]]] = {}
    root = etree.parse(str(path)).getroot()
    for ob in list(root.iter("obstacle")) + list(root.iter("dynamicObstacle")):
        rows = []
        for st in [ob.find("initialState"), *ob.findall("trajectory/state")]:
            if st is None:
                continue
            xy, t = pos(st), num(st, "time")
            if xy is None or t is None:
                continue
            rows.append((t, xy[0], xy[1], num(st, "orientation") or 0.0, abs(num(st, "velocity") or 0.0)))
        out[int(ob.get("id"))] = rows
    return out


def _track(obstacle: Any, dt: float, xml_states: Any) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and states (T, 4) x, y, heading (unwrapped), speed of an obstacle's box centre.

    :param xml_states: a callable returning :func:`_xml_states` of the file (evaluated only when needed)
    """
    states = [obstacle.initial_state]
    prediction = getattr(obstacle, "prediction", None)
    if prediction is not None and hasattr(prediction, "trajectory"):
        states += list(prediction.trajectory.state_list)
    rows = []
    for st in states:
        xy = _point(getattr(st, "position", None))
        if xy is None:
            break
        rows.append((float(st.time_step), *xy, _scalar(getattr(st, "orientation", 0.0)) or 0.0,
                     abs(_scalar(getattr(st, "velocity", 0.0)) or 0.0)))  # fmt: skip
    if len(rows) < len(states):  # the reader dropped states it could not type: read them from the XML
        rows = xml_states().get(int(obstacle.obstacle_id), rows)
    if not rows:
        raise CommonRoadImportError(f"obstacle {obstacle.obstacle_id} has no position")
    arr = np.array(sorted(rows), dtype=np.float64)
    return arr[:, 0] * dt, np.column_stack([arr[:, 1:3], np.unwrap(arr[:, 3]), arr[:, 4]])


def _resample(times: np.ndarray, states: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of (T, 4) states at query times; valid where inside the recorded interval."""
    eps = 1e-6
    valid = (query >= times[0] - eps) & (query <= times[-1] + eps)
    out = np.empty((len(query), states.shape[1]))
    for k in range(states.shape[1]):
        out[:, k] = np.interp(query, times, states[:, k])
    return out, valid


#: accepted range of the time-step ratio (see :func:`time_step_ratio`)
TIME_STEP_RATIO_RANGE = (0.8, 1.25)
#: m/s: pairs of consecutive recorded states slower than this on average do not enter the time-step ratio
_MOVING_SPEED = 1.0
TIME_STEP_CHECKS = ("raise", "warn", "ignore")


def time_step_ratio(tracks: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, int]:
    """How far the recorded positions advance per step, relative to what the recorded speeds and the declared time
    step say: the median over consecutive recorded states of moving vehicles of displacement / (dt * speed).

    A consistent recording gives 1 (within noise); a file whose declared ``timeStepSize`` is k times too small
    gives k (positions advance k times farther per step than speed * dt).

    :param tracks: (times (T,) in seconds at the declared time step, states (T, 4) x, y, heading, speed)
    :return: the ratio (nan when no vehicle moves at >= 1 m/s with a recorded speed) and the number of moving
        vehicles it was measured on
    """
    ratios, vehicles = [], 0
    for times, states in tracks:
        if len(times) < 2:
            continue
        step = np.diff(times)
        speed = 0.5 * (states[1:, 3] + states[:-1, 3])
        moving = (speed >= _MOVING_SPEED) & (step > 0)
        if not moving.any():
            continue
        vehicles += 1
        disp = np.linalg.norm(np.diff(states[:, :2], axis=0), axis=1)
        ratios.append(disp[moving] / (step[moving] * speed[moving]))
    if not ratios:
        return float("nan"), 0
    return float(np.median(np.concatenate(ratios))), vehicles


def check_time_step(path: Path, dt: float, tracks: list[tuple[np.ndarray, np.ndarray]], mode: str) -> float:
    """Refuse (``mode="raise"``), report (``"warn"``) or accept (``"ignore"``) a file whose recorded positions and
    speeds disagree under its declared time step (:func:`time_step_ratio` outside :data:`TIME_STEP_RATIO_RANGE`).

    :return: the measured ratio (nan if nothing moves)
    :raises CommonRoadImportError: naming the file, the time step and the ratio, with ``mode="raise"``
    """
    if mode == "ignore":
        return float("nan")
    ratio, vehicles = time_step_ratio(tracks)
    lo, hi = TIME_STEP_RATIO_RANGE
    if np.isfinite(ratio) and not lo <= ratio <= hi:
        message = (
            f"{path}: recorded positions and velocities disagree under the declared time step "
            f"timeStepSize={dt:g} s: median displacement / (dt * speed) over {vehicles} moving vehicles is "
            f"{ratio:.2f}, outside [{lo}, {hi}] (a time step of about {dt * ratio:.3g} s would fit); "
            'pass check_time_step="warn" or "ignore" to load it anyway'
        )
        if mode == "raise":
            raise CommonRoadImportError(message)
        warnings.warn(message, stacklevel=4)
    return ratio
