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


#: one demonstration in this many is held out for SFT's selection of its best epoch (5 %)
HELD_OUT_EVERY = 20


def clone_human_plans(model: Any, seeds: Sequence[int], progress_bar: bool = True, **kwargs: Any) -> dict[str, Any]:
    """SFT as every experiment does it: behaviour cloning of the human plans of the train scenes ``seeds``.

    The first 5 % of the scenes (one in :data:`HELD_OUT_EVERY`, at least one) are held out: their L2 error selects the
    epoch whose weights are kept (``sb3_rtw.sft.behaviour_cloning``'s ``validation``), measured in metres over the
    plan's ``x, y``.

    :param model: a GRPO model of any planner head
    :param seeds: train-split seeds of the demonstration scenes
    :param progress_bar: progress bars for the demonstrations and the epochs
    :param kwargs: further arguments of :func:`sb3_rtw.sft.behaviour_cloning` (``epochs``, ``batch_size``,
        ``learning_rate``, ``seed``, ``logger``, ``early_stopping`` ...)
    :return: the behaviour-cloning history
    """
    import rtw_drive

    from sb3_rtw.sft import behaviour_cloning, collect_demonstrations

    obs, actions = collect_demonstrations(rtw_drive.DrivingEnv(suite="train"), seeds, progress_bar=progress_bar)
    n_val = max(1, len(seeds) // HELD_OUT_EVERY)
    validation = (obs[:n_val], actions[:n_val])
    return behaviour_cloning(
        model, obs[n_val:], actions[n_val:], progress_bar=progress_bar, validation=validation, l2_dims=2, **kwargs
    )


def rollout_envs(n_envs: int | None, batch_size: int, group_size: int) -> int:
    """The sub-envs of a training env: ``n_envs``, or (None) one slot per plan of a GRPO rollout.

    With ``batch_size * group_size`` slots a rollout is one wave, so the batched scorer scores it in one call
    instead of one call per wave of ``n_envs`` plans (``DrivingVecEnv``'s cost is mostly per call). GRPO schedules the
    same episodes in the same order whatever the wave size, so the Gaussian head samples the same plans and trains to
    the same weights (bit for bit on one machine, :mod:`tests.test_rollout_waves`); the diffusion and token heads
    draw their noise per wave and denoising step, so another wave size gives them another random stream (the same
    distribution).

    :param n_envs: the configured sub-envs (None: the rollout size)
    :param batch_size: GRPO queries per rollout
    :param group_size: GRPO plans per query
    :return: the number of sub-envs
    """
    return int(n_envs) if n_envs is not None else int(batch_size) * int(group_size)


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


def save_figure(fig: Any, path: str, dpi: int) -> str:
    """Save a matplotlib figure to ``path`` atomically (:func:`atomic_file`; the format from the path's suffix) and
    close it, also when saving fails; returns ``path``."""
    import matplotlib.pyplot as plt

    try:
        with atomic_file(path, suffix=os.path.splitext(path)[1]) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return path
