"""Compiled kernels (numba) for the scorer's sequential parts, with the numpy code as the reference.

The kernels live next to the numpy code they replace; this module chooses between them and compiles:

- the tracker's 40 closed-loop steps (:mod:`rtw_drive.scoring.tracking`): they cannot be vectorised over time, each
  step's command reads the state the previous step produced; vectorised over plans with numpy, a step costs about
  65 array operations whatever the number of plans (a fixed ~4 ms per call for 8 plans or 512);
- the comfort tests C, C2 and HC (:mod:`rtw_drive.scoring.metrics.comfort`): twelve filters, their rounding and
  the bounds, one plan at a time, stopping at a plan's first failed check;
- the raster-code lookup of the map queries (:class:`rtw_drive.scoring.geometry.MaskBank`), the exact
  point-in-polygon test of the mixed raster cells (ray crossing with an error bound; an undecided point goes to
  shapely) and the route-band test (:class:`rtw_drive.scoring.geometry.SegmentBank`);
- the contact search (:mod:`rtw_drive.scoring.contacts`): per plan and agent a bounds test, then per time window
  and step the centre cull and the separating-axis test of the two boxes, the hits gathered into growing tables;
- lane keeping (:mod:`rtw_drive.scoring.passes`): plan by plan, every 10th step probed first (near the route
  and outside intersections at all of them means LK = 1), then the far steps counted up to the first failing run.

They run the numpy code's arithmetic plan by plan in the same order (additions and products are IEEE-exact in
both, so those agree bit for bit). ``sin``, ``cos`` and ``tan`` come from the C library here and from numpy's
own loops there, and the comfort filters sum in another order than BLAS (the rounding to 8 decimals absorbs that
but at a rounding boundary), so scores agree to about 1e-14 (``tests/test_kernels.py``). Each plan is computed on
its own, so a plan's result does not depend on the other plans of the call.

The backend is chosen once per process: ``numba`` when it can be imported (a dependency of rtw_drive), else the
numpy code with a warning; ``RTW_DRIVE_KERNELS=numpy`` in the environment or :func:`set_backend` picks the numpy
code (the tests compare the two). Compiled functions are cached on disk by numba (``cache=True``), so only the
first process on a machine pays the compilation (a few seconds).
"""

from __future__ import annotations

import os
import warnings

import numpy as np

BACKENDS = ("numba", "numpy")

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; this keeps the scorer usable without it
    numba = None


def _default_backend() -> str:
    choice = os.environ.get("RTW_DRIVE_KERNELS", "").strip().lower() or "numba"
    if choice not in BACKENDS:
        raise ValueError(f"RTW_DRIVE_KERNELS must be one of {BACKENDS}, got {choice!r}")
    if choice == "numba" and numba is None:  # pragma: no cover
        warnings.warn("numba is not installed: the scorer uses its numpy code (several times slower per call); "
                      "`pip install numba` to use the compiled kernels", stacklevel=2)  # fmt: skip
        return "numpy"
    return choice


_BACKEND = _default_backend()


def backend() -> str:
    """The kernels' backend of this process: ``"numba"`` or ``"numpy"``."""
    return _BACKEND


def set_backend(name: str) -> str:
    """Choose the kernels' backend (``"numba"`` or ``"numpy"``); returns the previous one.

    :param name: ``"numba"`` (compiled kernels) or ``"numpy"`` (the vectorised reference code)
    """
    global _BACKEND
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    if name == "numba" and numba is None:
        raise ValueError("backend 'numba' needs numba, which is not installed (`pip install numba`)")
    previous, _BACKEND = _BACKEND, name
    return previous


def _accepts_no_nrt() -> bool:
    """Whether numba takes ``_nrt=False`` (an option it has had since 0.19 but does not document)."""
    try:
        from numba.core.cpu import CPUTargetOptions
    except ImportError:  # pragma: no cover
        return False
    return hasattr(CPUTargetOptions, "_nrt")


_NO_NRT = {"_nrt": False} if numba is not None and _accepts_no_nrt() else {}


def jit(func):
    """``numba.njit(cache=True)`` (no fast-math: IEEE arithmetic in the written order) without numba's reference
    counting, or the function as is. For kernels that allocate no array (numba refuses to compile one that does):
    with reference counting, every array handed to a compiled function costs two atomic count updates per call,
    which made a point-by-point map test that reads 15 tables 7x slower (``benchmarks/bench_scoring.py``'s LK).
    A numba without the option compiles them with reference counting: the same results, slower."""
    if numba is None:  # pragma: no cover
        return func
    return numba.njit(cache=True, nogil=True, **_NO_NRT)(func)


def jit_alloc(func):
    """:func:`jit` with numba's reference counting, for the kernels that allocate arrays (scratch, growing tables)."""
    if numba is None:  # pragma: no cover
        return func
    return numba.njit(cache=True, nogil=True)(func)


_PI = float(np.pi)
_TWO_PI = 2.0 * np.pi


@jit
def wrap_angle(angle):  # pragma: no cover - compiled
    """One angle wrapped to [-pi, pi) with a floor, as ``rtw_drive.scoring.tracking.fast_wrap`` and
    ``rtw_drive.scoring.metrics.comfort.unwrap`` write it (the identity, exactly, within [-pi, pi))."""
    return angle - _TWO_PI * np.floor((angle + _PI) / _TWO_PI)
