"""What every experiment shares: the ``--planner`` choices, the demo's network sizes, a train-subset env, atomic
file writes."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator, Sequence
from typing import Any

#: ``--planner`` choices -> GRPO policy aliases
PLANNERS = {"gaussian": "RunWalkPolicy", "token": "TokenPolicy", "diffusion": "DiffusionPolicy"}


def default_policy_kwargs(planner: str) -> dict[str, Any]:
    """Network sizes of the demo's planners (the same MLP trunk for every head)."""
    if planner == "gaussian":
        # raw [-1, 1] maps onto the plan Box, so one initial std suits x, y and heading
        return dict(net_arch=[256, 256], action_scale="box", log_std_init=-2.0)
    return dict(net_arch=[256, 256])


def train_subset_env(n_envs: int, seeds: Sequence[int]) -> Any:
    """A DrivingVecEnv over the train scenes of ``seeds`` only (its ``query_seeds`` are those seeds).

    The scenes are the train split's own objects (shared with every other train env), so that the
    scorer's per-scene caches are shared too.
    """
    import rtw_drive

    env = rtw_drive.DrivingEnv(suite="train")
    scenes = [env.get_scene(int(s)) for s in seeds]
    return rtw_drive.DrivingVecEnv(num_envs=n_envs, scenes=scenes)


@contextlib.contextmanager
def atomic_file(path: str, suffix: str = "") -> Iterator[str]:
    """A temporary path in ``path``'s folder that replaces ``path`` when the block ends without an error.

    A crash or Ctrl-C while writing leaves ``path`` as it was (the temporary file is removed)::

        with atomic_file("out/table.md") as tmp:
            with open(tmp, "w") as f:
                f.write(text)

    :param path: the file to write (its folder is created)
    :param suffix: the temporary file's suffix (e.g. ``".png"``, for writers that pick the format by it)
    """
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    # a fresh name rather than tempfile.mkstemp, whose file is private (0600): the writer creates it with the
    # user's usual permissions, which the result then keeps
    tmp = os.path.join(folder, f".{os.path.basename(path)}.tmp-{os.getpid()}-{time.monotonic_ns()}{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_text(path: str, text: str) -> None:
    """Write ``text`` to ``path`` atomically (:func:`atomic_file`)."""
    with atomic_file(path) as tmp, open(tmp, "w") as f:
        f.write(text)
