"""The examples run end to end with a tiny budget (each is a script a user copies; they must keep working)."""

from __future__ import annotations

import os
import subprocess
import sys

ROOT = os.path.normpath(os.path.join(os.path.dirname(__file__), ".."))


def _run(script: str, *args: str, env: dict[str, str] | None = None, timeout: int = 240) -> str:
    proc = subprocess.run(
        [sys.executable, os.path.join(ROOT, "examples", script), *args],
        cwd=ROOT,
        env={**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1", **(env or {})},
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout


def test_run_then_walk_example_writes_walk_end_when_an_epoch_is_not_whole_updates(tmp_path):
    # 50 scenes, 32 queries per update: 3 Run epochs = 5 updates, 2 Walk epochs = 4 (5 x 50 x 8 steps is 7.8 updates)
    out = _run("run_then_walk.py", "--scenes", "50", "--out", str(tmp_path))
    from sb3_rtw.grpo import GRPO

    assert "stages [('run', 0), ('walk', 1280)]" in out
    assert (tmp_path / "run_end.zip").is_file() and (tmp_path / "walk_end.zip").is_file()
    state = GRPO.load(str(tmp_path / "walk_end.zip"), device="cpu").schedule_state
    assert state["done"] and state["transitions"] == [["run", 0], ["walk", 5 * 256]]


def test_drop_in_sb3_example(tmp_path):
    out = _run("drop_in_sb3.py", "--out", str(tmp_path), env={"RTW_EXAMPLE_TIMESTEPS": "256"})
    assert "navtest PDMS over 10 queries" in out
    assert (tmp_path / "grpo_rtw_drive.zip").exists()
    assert any(name.endswith(".zip") for name in os.listdir(tmp_path / "checkpoints"))
    assert (tmp_path / "eval" / "evaluations.npz").exists() and (tmp_path / "best" / "best_model.zip").exists()


def test_custom_scoring_env_example():
    out = _run("custom_scoring_env.py", "--timesteps", "512", "--sft-epochs", "5")
    lines = [line for line in out.splitlines() if line.startswith(("SFT", "Run -> Walk"))]
    assert len(lines) == 2 and all("pdms" in line for line in lines)


def test_custom_scoring_env_provides_the_metrics_contract():
    import numpy as np
    import rtw_drive

    sys.path.insert(0, os.path.join(ROOT, "examples"))
    try:
        from custom_scoring_env import CorridorPlanningEnv
    finally:
        sys.path.pop(0)
    env = CorridorPlanningEnv()
    obs, info = env.reset(seed=3)
    _, reward, terminated, _, step_info = env.step(info["human_plan"])
    assert set(rtw_drive.METRIC_KEYS) <= set(step_info["metrics"])
    assert terminated and reward == step_info["metrics"]["pdms"]
    # the expert is safe, and a plan through the obstacle is not
    assert step_info["metrics"]["nc"] == 1.0 and step_info["metrics"]["endpoint_l1"] == 0.0
    centre = obs[:2] * np.array([20.0, 3.0])
    through = np.stack([np.linspace(centre[0] / 8, 2 * centre[0], 8), np.full(8, centre[1])], axis=1)
    assert env.score(through)["nc"] == 0.0 and env.score(through)["pdms"] == 0.0
