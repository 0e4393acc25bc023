"""Interrupting and resuming ``sb3-rtw train`` and ``sb3-rtw demo``: Ctrl-C, periodic checkpoints, ``--resume DIR``.

- :func:`graceful_interrupt`: while training, the first Ctrl-C (SIGINT) asks training to stop at the next env step
  (:class:`StopOnInterrupt` returns False there); GRPO puts the counters of the rollout it cuts short back to the
  rollout's start, so the model saved next is the state between two updates. A second Ctrl-C stops at once. The
  command then prints one line (:class:`Interrupted`'s), nothing at the Ctrl-C itself.
- :class:`PeriodicCheckpoint`: ``<out>/checkpoint.zip`` every ``every`` timesteps (saved atomically, between updates).
- :func:`latest_checkpoint`: which of a run folder's zips is the furthest along (``num_timesteps``, read from the zip
  without loading it), so that ``--resume DIR`` continues from it with the same stage schedule (the schedule's state
  is saved in every GRPO zip).
- :class:`Interrupted`: what the experiments raise after saving, with the one line the CLI prints.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import warnings
import zipfile
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from sb3_rtw.experiments.common import write_text

#: the file name of the periodic and Ctrl-C checkpoints in a run folder
CHECKPOINT = "checkpoint.zip"
#: exit status of a run stopped by Ctrl-C (128 + SIGINT, as shells report it)
EXIT_INTERRUPTED = 130


class Interrupted(Exception):
    """Training was stopped by Ctrl-C; the current model was saved (``checkpoint``). ``str()`` is one line."""

    def __init__(self, message: str, checkpoint: str | None = None):
        super().__init__(message)
        self.checkpoint = checkpoint


class InterruptFlag:
    """Set by the first Ctrl-C while :func:`graceful_interrupt` is active."""

    def __init__(self) -> None:
        self.requested = False


@contextlib.contextmanager
def graceful_interrupt(message: str | None = None):
    """Turn the first SIGINT into a request (:attr:`InterruptFlag.requested`) instead of a ``KeyboardInterrupt``.

    Outside the main thread (where signal handlers cannot be set) it yields a flag that is never set. The commands
    print nothing at the first Ctrl-C: training stops at the next env step and the one line of :class:`Interrupted`
    says what was saved and how to go on (a second Ctrl-C stops at once, saving nothing).

    :param message: printed to stderr at the first Ctrl-C (None: nothing)
    """
    flag = InterruptFlag()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, frame: Any) -> None:
        if flag.requested:
            raise KeyboardInterrupt
        flag.requested = True
        if message:
            print(message, file=sys.stderr, flush=True)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


class StopOnInterrupt(BaseCallback):
    """Stop training at the next env step once ``flag.requested`` is set (see :func:`graceful_interrupt`)."""

    def __init__(self, flag: InterruptFlag):
        super().__init__()
        self.flag = flag

    def _on_step(self) -> bool:
        return not self.flag.requested


class PeriodicCheckpoint(BaseCallback):
    """Save ``path`` every ``every`` timesteps, between two updates (at the start of a rollout).

    :param path: the checkpoint file (overwritten atomically each time)
    :param every: timesteps between two checkpoints
    :param on_save: called after each save (e.g. to write what the run needs besides the model)
    :param verbose: 1 prints each save
    """

    def __init__(self, path: str, every: int, on_save: Callable[[], None] | None = None, verbose: int = 0):
        super().__init__(verbose)
        if int(every) < 1:
            raise ValueError(f"checkpoint every must be a positive number of timesteps, got {every!r}")
        self.path = path
        self.every = int(every)
        self.on_save = on_save
        self._next = 0

    def _on_training_start(self) -> None:
        self._next = (int(self.model.num_timesteps) // self.every + 1) * self.every

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self._next:
            self.model.save(self.path)
            if self.on_save is not None:
                self.on_save()
            if self.verbose:
                print(f"[checkpoint] {self.path} at timestep {self.model.num_timesteps}", flush=True)
            self._next = (int(self.model.num_timesteps) // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True


def zip_num_timesteps(path: str) -> int | None:
    """``num_timesteps`` of an SB3 model zip, read from its ``data`` entry (None if unreadable)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return int(json.loads(archive.read("data"))["num_timesteps"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def read_model_zip(path: str, key: str = "model") -> dict[str, Any]:
    """The ``data`` of an SB3 model zip (its constructor arguments, spaces, ``policy_class``), read without building it.

    What a user may pass by mistake is a :class:`~sb3_rtw.experiments.config.ConfigError` naming ``key``: a file that is
    not a zip or is truncated, a zip that no SB3 ``save`` wrote.

    :param path: the zip
    :param key: the option or config key that named it (for the message)
    :raises FileNotFoundError: when ``path`` does not exist
    """
    import zlib

    from stable_baselines3.common.save_util import json_to_data

    from sb3_rtw.experiments.config import ConfigError

    if not os.path.isfile(path):
        raise FileNotFoundError(f"{key}: no such file {path!r}")
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            if "data" not in names:
                torch_file = any(name.endswith("data.pkl") for name in names)
                what = "a torch file: a policy saved by policy.save, or a truncated model zip" if torch_file else "truncated?"
                raise ConfigError(key, f"{path!r} is no model saved by GRPO.save: a zip without its 'data' entry ({what})")
            text = archive.read("data").decode()
    except (zipfile.BadZipFile, zlib.error, EOFError, UnicodeDecodeError, OSError) as error:
        reason = "not a zip file" if isinstance(error, zipfile.BadZipFile) else f"unreadable ({error})"
        raise ConfigError(
            key, f"{path!r} is not a model saved by GRPO.save ({reason}; truncated or another format?)"
        ) from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return json_to_data(text)
    except ValueError as error:
        raise ConfigError(key, f"{path!r}: its 'data' entry is not SB3's JSON ({error})") from None


def zip_planner(data: dict[str, Any]) -> str | None:
    """The ``--planner`` name (``gaussian``, ``token``, ``diffusion``) of a model zip's ``policy_class`` (None: none)."""
    from sb3_rtw.policies import POLICY_ALIASES, DiffusionTrajectoryPolicy, RunWalkPolicy, TokenTrajectoryPolicy

    policy_class = data.get("policy_class")
    if isinstance(policy_class, str):  # saved with the alias
        policy_class = POLICY_ALIASES.get(policy_class)
    heads = {"gaussian": RunWalkPolicy, "token": TokenTrajectoryPolicy, "diffusion": DiffusionTrajectoryPolicy}
    if isinstance(policy_class, type):
        return next((name for name, head in heads.items() if issubclass(policy_class, head)), None)
    return None


def policy_name(data: dict[str, Any]) -> str:
    """The name of a model zip's policy class, for messages."""
    policy_class = data.get("policy_class")
    return getattr(policy_class, "__name__", str(policy_class))


def latest_checkpoint(folder: str, names: Sequence[str]) -> str | None:
    """The zip among ``folder/<name>`` furthest along (largest ``num_timesteps``; on a tie the later in ``names``).

    :param folder: the run folder
    :param names: candidate file names, in order of preference on a tie (e.g. ``sft.zip``, stage ends, checkpoint)
    """
    best, best_steps = None, -1
    for name in names:
        path = os.path.join(folder, name)
        steps = zip_num_timesteps(path) if os.path.exists(path) else None
        if steps is not None and steps >= best_steps:
            best, best_steps = path, steps
    return best


def write_json(path: str, data: Any) -> None:
    """Write ``data`` as JSON atomically (:func:`sb3_rtw.experiments.common.atomic_file`)."""
    write_text(path, json.dumps(data, indent=2, default=float))


def stage_summary(schedule: Any) -> str:
    """Where a stage schedule stands, for the interrupt message: ``stage 'walk' (2 of 2, 40 %)``."""
    try:
        progress, index, n = schedule._stage_progress(), schedule.stage_index, len(schedule.stages)
        return f"stage {schedule.current_stage.name!r} ({index + 1} of {n}, {100 * progress:.0f} %)"
    except (AttributeError, KeyError, IndexError, ZeroDivisionError):
        return "the stage schedule"


@contextlib.contextmanager
def no_traceback_on_interrupt(what: str) -> Iterator[None]:
    """Turn a ``KeyboardInterrupt`` (a Ctrl-C outside training, or a second one) into :class:`Interrupted`."""
    try:
        yield
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted during {what}") from None


__all__ = [
    "CHECKPOINT",
    "EXIT_INTERRUPTED",
    "InterruptFlag",
    "Interrupted",
    "PeriodicCheckpoint",
    "StopOnInterrupt",
    "graceful_interrupt",
    "latest_checkpoint",
    "no_traceback_on_interrupt",
    "policy_name",
    "read_model_zip",
    "stage_summary",
    "write_json",
    "zip_num_timesteps",
    "zip_planner",
]
