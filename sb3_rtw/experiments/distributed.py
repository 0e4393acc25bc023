"""Experiments on a Ray cluster: :class:`RayExecutor`, the executor that ``sb3-rtw recipes --ray [ADDRESS]`` hands to
:func:`sb3_rtw.experiments.recipe_table.run_trials` (optional extra ``[ray]``, docs/distributed.md).

Each ``submit(fn, *args)`` is one Ray task, returned as a :class:`concurrent.futures.Future`. A trial is a pure
function of its spec (it sets its own seeds and torch thread count), so its result is the one the sequential run
gives. Tasks run in the driver's working directory when that folder exists on the worker's node (relative output
paths then mean the same folder); trials read the SFT checkpoints that earlier trials wrote, so on a cluster the
output folder must be on a filesystem every node shares.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError("sb3-rtw recipes --ray needs Ray: pip install 'sb3-rtw[ray]'") from exc
    return ray


def _call_in(cwd: str, fn: Callable[..., Any], args: tuple, kwargs: dict[str, Any]) -> Any:
    """Run ``fn(*args, **kwargs)`` in ``cwd`` (when the folder exists here), as the body of a Ray task."""
    if os.path.isdir(cwd):
        os.chdir(cwd)
    return fn(*args, **kwargs)


class RayExecutor:
    """Runs each submitted call as a Ray task (the ``submit(fn, *args) -> future`` seam of ``run_trials``).

    :param address: the Ray cluster to join when Ray is not initialised yet, as ``ray.init`` takes it (``"auto"``: the
        cluster that ``ray start`` started on this machine; ``"host:6379"``; ``"ray://host:10001"``; None:
        ``RAY_ADDRESS``, else the cluster last started on this machine, else a new local Ray)
    :param num_cpus: CPUs each task reserves (the trials' torch thread count)
    :param max_retries: how often Ray re-runs a task whose worker died (a trial is a pure function of its spec and
        writes its files atomically, so a re-run is safe); an exception raised by the task itself is not retried
    :param working_dir: the folder tasks run in (default: this process's working directory)
    """

    def __init__(
        self, address: str | None = None, num_cpus: float = 1.0, max_retries: int = 1, working_dir: str | None = None
    ) -> None:
        if not num_cpus > 0:
            raise ValueError(f"num_cpus must be > 0, got {num_cpus!r}")
        if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
            raise ValueError(f"max_retries must be a non-negative integer, got {max_retries!r}")
        ray = _import_ray()
        self.started = not ray.is_initialized()
        if self.started:
            ray.init(address=address)
        self.cwd = os.path.abspath(working_dir or os.getcwd())
        self._task = ray.remote(_call_in).options(num_cpus=num_cpus, max_retries=max_retries)

    def submit(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Future:
        """Run ``fn(*args, **kwargs)`` as a Ray task; its future (``done()``, ``result()`` re-raises the task's error)."""
        return self._task.remote(self.cwd, fn, args, kwargs).future()

    def shutdown(self, wait: bool = True) -> None:
        """Disconnect from Ray if this executor connected (``wait`` for ``concurrent.futures`` compatibility)."""
        if self.started:
            _import_ray().shutdown()
            self.started = False

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.shutdown()
