"""``sb3-rtw train`` / ``demo`` as a new user meets them (issue 12): whole-update budgets, the config schema's
one-line errors, Ctrl-C (a real SIGINT) saving a checkpoint, ``--resume DIR`` continuing the same stage schedule,
``--threads`` / ``--device`` / ``--checkpoint-every``, and the progress of ``eval``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import yaml
from train_configs import TINY
from train_configs import write_config as _write

from sb3_rtw.cli import main
from sb3_rtw.stages import schedule_timesteps

ROOT = os.path.normpath(os.path.join(os.path.dirname(__file__), ".."))


def _schedule(zip_path: str) -> dict:
    from sb3_rtw.grpo import GRPO

    return GRPO.load(zip_path, device="cpu").schedule_state


# ------------------------------------------------------------------------------------ item 1: train's budget
def test_train_runs_the_last_stage_to_its_end(tmp_path):
    from sb3_rtw import recipes
    from sb3_rtw.experiments.training import train_recipe

    out = tmp_path / "run"
    result = train_recipe({**TINY, "out": str(out)}, recipe="run_then_walk", progress_bar=False, verbose=0)
    stages = recipes.run_then_walk(run_epochs=1, walk_epochs=1)
    total = schedule_timesteps(stages, 20, 4, 16)
    assert total == 4 * 64  # 2 updates per stage, where 2 epochs x 20 scenes x 4 plans would stop after 3
    assert (out / "walk_end.zip").is_file() and result["num_timesteps"] == total
    assert result["transitions"] == [("run", 0), ("walk", 2 * 64)]
    assert _schedule(str(out / "walk_end.zip"))["done"]


# ------------------------------------------------------------------------------- item 4: the config schema
@pytest.mark.parametrize(
    "change,key,allowed",
    [
        ({"env": {"n_env": 8}}, "env.n_env", "n_envs, scenes"),
        ({"eval": {"suit": "navhard"}}, "eval.suit", "n_scenes, suite"),
        ({"env": {"scenes": -5}}, "env.scenes", "[1, 4096]"),
        ({"eval": True}, "eval", "a mapping with the keys n_scenes, suite"),
        ({"grpo": {"num_generations": 4}}, "grpo.num_generations", "group_size"),
        ({"grpo": {"learning_rate": "fast"}}, "grpo.learning_rate", "a number > 0"),
        ({"recipe": {"run_epoch": 1}}, "recipe.run_epoch", "run_epochs"),
        ({"policy_kwargs": {"net_arc": [16]}}, "policy_kwargs.net_arc", "net_arch"),
        ({"planner": "transformer"}, "planner", "'diffusion', 'gaussian', 'token'"),
    ],
)
def test_config_mistakes_are_one_line_naming_the_key_exit_2(tmp_path, capsys, change, key, allowed):
    out = tmp_path / "out"
    path = _write(tmp_path / "bad.yaml", {**TINY, "out": str(out), **change})
    assert main(["train", "--recipe", "run_then_walk", "--config", path]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"{key}:" in lines[0] and allowed in lines[0], lines[0]
    assert not out.exists()  # refused before anything ran


def test_yaml_that_does_not_parse_is_one_line(tmp_path, capsys):
    path = tmp_path / "broken.yaml"
    path.write_text("env:\n  n_envs: [8\n")
    assert main(["train", "--recipe", "run_then_walk", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "not valid YAML" in err


def test_the_bundled_configs_check_out():
    from sb3_rtw.experiments.config import load_train_config

    for name in sorted(os.listdir(os.path.join(ROOT, "configs"))):
        if name.endswith(".yaml"):
            path = os.path.join(ROOT, "configs", name)
            with open(path) as f:
                named = bool((yaml.safe_load(f).get("recipe") or {}).get("name"))
            load_train_config(path, recipe=None if named else "run_then_walk")  # else the file says --recipe


# ------------------------------------------------------------------ item 10: Ctrl-C and --resume, train
def _start(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "sb3_rtw", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def test_ctrl_c_in_train_saves_a_checkpoint_and_resume_continues_the_schedule(tmp_path):
    out = tmp_path / "run"
    config = {**TINY, "recipe": {"run_epochs": 2, "walk_epochs": 2}, "grpo": {**TINY["grpo"], "batch_size": 4}}
    path = _write(tmp_path / "long.yaml", config)  # 10 + 10 updates of 16 steps
    args = ["train", "--recipe", "run_then_walk", "--config", path, "--out", str(out), "--no-progress-bar"]
    proc = _start([*args, "--checkpoint-every", "32", "--threads", "1", "--device", "cpu"])
    lines = []
    try:
        for line in proc.stdout:  # wait until training is under way (the first periodic checkpoint)
            lines.append(line)
            if line.startswith("[checkpoint]"):
                proc.send_signal(signal.SIGINT)
                break
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert any(line.startswith("[checkpoint]") for line in lines), "".join(lines) + stderr
    assert proc.returncode == 130, stderr[-3000:]
    assert "Traceback" not in stderr, stderr[-3000:]
    assert len(stderr.strip().splitlines()) == 1, stderr  # one line, as README says (issue 23)
    message = stderr.strip().splitlines()[-1]
    assert message.startswith("sb3-rtw train: interrupted at timestep") and f"--resume {out}" in message, message
    assert (out / "checkpoint.zip").is_file() and not (out / "walk_end.zip").exists()
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["threads"] == 1 and saved["device"] == "cpu" and saved["checkpoint_every"] == 32

    resumed = _start(["train", "--resume", str(out), "--no-progress-bar"])
    stdout, stderr = resumed.communicate(timeout=240)
    assert resumed.returncode == 0, stderr[-3000:]
    assert f"resuming {out} from" in stdout
    state = _schedule(str(out / "walk_end.zip"))
    # the uninterrupted schedule: 2 epochs = 10 updates of 16 steps per stage
    assert state["done"] and state["transitions"] == [["run", 0], ["walk", 10 * 16]]
    from sb3_rtw.grpo import GRPO

    assert GRPO.load(str(out / "final.zip"), device="cpu").num_timesteps == 20 * 16


# ------------------------------------------------------------------- item 1 and 10: the demo, in process
def _tiny_demo(out, **overrides):
    from sb3_rtw.experiments.demo import DemoConfig

    values = dict(
        out=str(out), n_envs=8, sft_scenes=20, sft_epochs=1, sft_batch_size=16, rl_scenes=20, run_epochs=3, walk_epochs=3,
        group_size=4, batch_size=8, eval_scenes=8, evals_per_epoch=1, final_scenes=8, panel_scenes=1, image_every=100,
        policy_kwargs={"net_arch": [16]},
    )  # fmt: skip
    values.update(overrides)
    return DemoConfig(**values)


def test_demo_ctrl_c_saves_and_resume_finishes_with_the_same_schedule(tmp_path):
    from sb3_rtw.experiments.checkpoints import Interrupted
    from sb3_rtw.experiments.demo import DemoConfig, run_demo

    out = tmp_path / "demo"
    config = _tiny_demo(out, checkpoint_every=64)
    # 20 scenes, 8 queries per update: 3 epochs = 7.5 -> 8 updates per stage (epochs x scenes x group_size: 15 updates)
    expected = [("run", 0), ("walk", 8 * 32)]
    stop = threading.Event()

    def interrupt_when_training() -> None:  # a real SIGINT, sent once the first periodic checkpoint exists
        while not stop.is_set():
            if (out / "checkpoint.zip").exists():
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.01)

    watcher = threading.Thread(target=interrupt_when_training, daemon=True)
    watcher.start()
    try:
        with pytest.raises(Interrupted, match="continue with: sb3-rtw demo --resume"):
            run_demo(config, progress_bar=False, verbose=0)
    finally:
        stop.set()
        watcher.join()
    assert not (out / "walk_end.zip").exists() and (out / "sft.zip").exists()
    summary = run_demo(DemoConfig.load(str(out)), progress_bar=False, verbose=0, resume=True)
    assert summary["transitions"] == expected
    assert (out / "walk_end.zip").is_file() and (out / "table.md").is_file()
    assert {"sft", "run", "walk"} <= {record["stage"] for record in summary["history"]}


def test_eval_shows_its_progress(tmp_path, capsys):
    import rtw_drive

    from sb3_rtw.grpo import GRPO

    env = rtw_drive.DrivingVecEnv(4, scenes=rtw_drive.make_scenes("train", range(4)))
    GRPO("RunWalkPolicy", env, policy_kwargs=dict(net_arch=[16], action_scale="box")).save(str(tmp_path / "m.zip"))
    assert main(["eval", str(tmp_path / "m.zip"), "--n-scenes", "4"]) == 0
    captured = capsys.readouterr()
    assert "evaluating" in captured.out and "evaluate m: 100%" in captured.err
    assert "| m |" in captured.out
