"""A restricted unpickler for NAVSIM metric caches: no NAVSIM or nuPlan install, no code from the file.

A pickle is a small program: unpickling it with :func:`pickle.load` may import and call anything the file names.
:class:`CacheUnpickler` resolves only the globals a NAVSIM metric cache names (the NAVSIM and nuPlan classes of
:data:`NAVSIM_CLASSES`, numpy's array reconstruction, ``shapely.io.from_wkb`` and ``pathlib``'s path classes) and
maps every NAVSIM / nuPlan class to a plain stand-in (:class:`Record` or :class:`Enum`), whose construction only
stores its arguments; any other global raises :class:`UnsafePickleError` naming it. numpy arrays written by
numpy 1.x (``numpy.core...``) and 2.x (``numpy._core...``) are both accepted.
"""

from __future__ import annotations

import io
import pathlib
import pickle
from typing import Any

import numpy as np
import shapely


class UnsafePickleError(pickle.UnpicklingError):
    """The pickle names a global outside the metric-cache allow-list (the message names it)."""


class Record:
    """Stand-in for a NAVSIM / nuPlan class: it keeps what the pickle gives it and runs nothing.

    Objects pickled from their ``__dict__`` (or slots) get their state as attributes; classes pickled by calling
    them with their inputs (``__reduce__``: ``PDMPath``, ``PDMOccupancyMap``, ...) keep the inputs in ``args``.
    ``qualname`` is the ``module.Class`` name the pickle used.
    """

    qualname = "Record"

    def __new__(cls, *args: Any, **kwargs: Any) -> Record:
        obj = object.__new__(cls)
        obj.__dict__["args"] = args
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.__dict__["args"] = args

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2 and (state[0] is None or isinstance(state[0], dict)):
            merged = dict(state[0] or {})
            merged.update(state[1] or {})
            state = merged
        if not isinstance(state, dict):
            raise pickle.UnpicklingError(f"{self.qualname}: unexpected pickled state of type {type(state).__name__}")
        for key, value in state.items():
            if not isinstance(key, str) or key == "args":
                raise pickle.UnpicklingError(f"{self.qualname}: unexpected attribute name {key!r}")
            self.__dict__[key] = value

    def __repr__(self) -> str:
        return f"<{self.qualname} stand-in>"


class Enum(Record):
    """Stand-in for an enum member pickled by value (``TrackedObjectType(0)``, ``SemanticMapLayer(17)``)."""

    @property
    def value(self) -> Any:
        return self.args[0] if self.args else None


#: The NAVSIM / nuPlan globals a metric cache names (module, class) -> "record" or "enum".
NAVSIM_CLASSES: dict[tuple[str, str], str] = {
    ("navsim.planning.metric_caching.metric_cache", "MetricCache"): "record",
    ("navsim.planning.metric_caching.metric_cache", "MapParameters"): "record",
    ("navsim.common.dataclasses", "Trajectory"): "record",
    ("navsim.common.enums", "SceneFrameType"): "enum",
    ("navsim.planning.simulation.planner.pdm_planner.observation.pdm_observation", "PDMObservation"): "record",
    ("navsim.planning.simulation.planner.pdm_planner.observation.pdm_occupancy_map", "PDMOccupancyMap"): "record",
    ("navsim.planning.simulation.planner.pdm_planner.observation.pdm_occupancy_map", "PDMDrivableMap"): "record",
    ("navsim.planning.simulation.planner.pdm_planner.utils.pdm_path", "PDMPath"): "record",
    ("nuplan.common.actor_state.agent", "Agent"): "record",
    ("nuplan.common.actor_state.static_object", "StaticObject"): "record",
    ("nuplan.common.actor_state.car_footprint", "CarFootprint"): "record",
    ("nuplan.common.actor_state.dynamic_car_state", "DynamicCarState"): "record",
    ("nuplan.common.actor_state.ego_state", "EgoState"): "record",
    ("nuplan.common.actor_state.oriented_box", "OrientedBox"): "record",
    ("nuplan.common.actor_state.scene_object", "SceneObjectMetadata"): "record",
    ("nuplan.common.actor_state.state_representation", "StateSE2"): "record",
    ("nuplan.common.actor_state.state_representation", "StateVector2D"): "record",
    ("nuplan.common.actor_state.state_representation", "TimePoint"): "record",
    ("nuplan.common.actor_state.state_representation", "Point2D"): "record",
    ("nuplan.common.actor_state.tracked_objects", "TrackedObjects"): "record",
    ("nuplan.common.actor_state.tracked_objects_types", "TrackedObjectType"): "enum",
    ("nuplan.common.actor_state.vehicle_parameters", "VehicleParameters"): "record",
    ("nuplan.common.actor_state.waypoint", "Waypoint"): "record",
    ("nuplan.common.maps.maps_datatypes", "SemanticMapLayer"): "enum",
    ("nuplan.planning.simulation.observation.observation_type", "DetectionsTracks"): "record",
    ("nuplan.planning.simulation.trajectory.interpolated_trajectory", "InterpolatedTrajectory"): "record",
    ("nuplan.planning.simulation.trajectory.trajectory_sampling", "TrajectorySampling"): "record",
}


def _numpy_global(name: str) -> Any:
    """numpy's array reconstruction helpers, wherever the installed numpy keeps them."""
    if name == "ndarray":
        return np.ndarray
    if name == "dtype":
        return np.dtype
    if name in ("_reconstruct", "scalar"):
        try:
            from numpy._core import multiarray  # numpy >= 2
        except ImportError:  # pragma: no cover - numpy 1.x
            from numpy.core import multiarray  # type: ignore[no-redef]
        return getattr(multiarray, name)
    if name == "_frombuffer":
        try:
            from numpy._core import numeric
        except ImportError:  # pragma: no cover - numpy 1.x
            from numpy.core import numeric  # type: ignore[no-redef]
        return numeric._frombuffer
    raise KeyError(name)


#: numpy globals by (module, name); both numpy 1.x and 2.x module paths.
_NUMPY_GLOBALS = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    *((prefix + ".multiarray", n) for prefix in ("numpy.core", "numpy._core") for n in ("_reconstruct", "scalar")),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
}

_SHAPELY_GLOBALS = {("shapely.io", "from_wkb"): shapely.from_wkb, ("shapely.wkb", "loads"): shapely.from_wkb}
_PATH_GLOBALS = {
    ("pathlib", name): pathlib.PurePosixPath if "Windows" not in name else pathlib.PureWindowsPath
    for name in ("PosixPath", "Path", "PurePosixPath", "PurePath", "WindowsPath", "PureWindowsPath")
}

_STAND_INS: dict[tuple[str, str], type] = {}


def stand_in(module: str, name: str) -> type:
    """The stand-in class of an allowed NAVSIM / nuPlan global (one class per global, made on first use)."""
    key = (module, name)
    cls = _STAND_INS.get(key)
    if cls is None:
        base = Enum if NAVSIM_CLASSES[key] == "enum" else Record
        cls = type(name, (base,), {"qualname": f"{module}.{name}", "__module__": __name__})
        _STAND_INS[key] = cls
    return cls


def class_name(obj: Any) -> str:
    """The ``module.Class`` name a stand-in was pickled as ("" for anything else)."""
    return obj.qualname if isinstance(obj, Record) else ""


class CacheUnpickler(pickle.Unpickler):
    """:class:`pickle.Unpickler` whose ``find_class`` allows only the globals of a NAVSIM metric cache."""

    def find_class(self, module: str, name: str) -> Any:
        key = (module, name)
        if key in NAVSIM_CLASSES:
            return stand_in(module, name)
        if key in _NUMPY_GLOBALS:
            return _numpy_global(name)
        if key in _SHAPELY_GLOBALS:
            return _SHAPELY_GLOBALS[key]
        if key in _PATH_GLOBALS:
            return _PATH_GLOBALS[key]
        raise UnsafePickleError(
            f"global {module}.{name} is not allowed in a NAVSIM metric cache (refused; only NAVSIM / nuPlan classes, "
            "numpy arrays, shapely geometries and paths are)"
        )


def loads(data: bytes) -> Any:
    """Unpickle ``data`` (the decompressed bytes of a metric cache) with :class:`CacheUnpickler`."""
    return CacheUnpickler(io.BytesIO(data)).load()
