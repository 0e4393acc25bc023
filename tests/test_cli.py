"""The main job: the sb3-rtw CLI (demo / train / eval), its tables, figures and TensorBoard callbacks."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_rtw.experiments.plotting import markdown_table, plot_bev_panels, plot_stage_evolution
from sb3_rtw.tb import GroupSpreadCallback, HParamsCallback, PeriodicEvalCallback, PlanImageCallback, log_hparams

ROOT = os.path.normpath(os.path.join(os.path.dirname(__file__), ".."))
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: table.md of ``sb3-rtw demo --quick`` (seed 0, one torch thread), recorded before the re-layout of issue 14
GOLDEN_DEMO_TABLE = os.path.join(ROOT, "tests", "data", "demo_quick_table.md")
#: set to 1 to rewrite the golden files from this run instead of comparing with them (after an intended change)
UPDATE_GOLDEN = "SB3_RTW_UPDATE_GOLDEN"


def _is_png(path: str) -> bool:
    with open(path, "rb") as f:
        return f.read(8) == PNG_MAGIC and os.path.getsize(path) > 1000


def _check_golden(text: str, path: str, what: str) -> None:
    """Assert ``text`` equals the golden file ``path``, or rewrite the file when ``SB3_RTW_UPDATE_GOLDEN=1``."""
    if os.environ.get(UPDATE_GOLDEN) == "1":
        tmp = f"{path}.tmp"
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    with open(path) as f:
        expected = f.read()
    assert text == expected, (
        f"{what} differs from {os.path.relpath(path, ROOT)}:\n--- expected\n{expected}\n--- got\n{text}\n"
        f"If the change is intended, re-record it with {UPDATE_GOLDEN}=1 .venv/bin/pytest tests/test_cli.py -k demo_quick"
    )


def _tb_events(log_dir: str) -> list:
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    events = []
    for root, _, files in os.walk(log_dir):
        for name in files:
            if name.startswith("events.out.tfevents"):
                events.extend(EventFileLoader(os.path.join(root, name)).Load())
    return events


def _tb_plugins_and_tags(log_dir: str) -> tuple[set[str], set[str]]:
    plugins, tags = set(), set()
    for event in _tb_events(log_dir):
        for value in event.summary.value:
            tags.add(value.tag)
            if value.metadata.plugin_data.plugin_name:
                plugins.add(value.metadata.plugin_data.plugin_name)
    return plugins, tags


class TargetEnv(gym.Env):
    """One-step env that resets from its seed and reports a metrics mapping (a tiny stand-in for rtw_drive)."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.query_seeds = np.arange(32)
        self._target = np.zeros(2, np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._target = np.random.default_rng(seed).uniform(-0.8, 0.8, 2).astype(np.float32)
        return self._target.copy(), {"human_plan": self._target.copy()}

    def step(self, action):
        err = float(np.abs(np.asarray(action) - self._target).sum())
        metrics = {"pdms": float(np.exp(-err)), "nc": 1.0, "dac": float(err < 1.0), "endpoint_l1": err}
        return self._target.copy(), metrics["pdms"], True, False, {"metrics": metrics}


# ------------------------------------------------------------------------------------------ tables / figures
def test_markdown_table():
    rows = {"Human": {"nc": 99.0, "pdms": 94.8}, "SFT": {"nc": 97.25, "pdms": 80.0}, "Walk": {"nc": 98.0, "pdms": 85.0}}
    text = markdown_table(rows, bold_best=True)
    lines = text.strip().splitlines()
    assert lines[0] == "| Method | NC | DAC | EP | TTC | C | PDMS | EPDMS |"
    assert len(lines) == 2 + 3
    assert lines[3].startswith("| SFT | 97.2 | - |")  # missing keys show as '-'
    assert "**85.0**" in lines[4] and "**98.0**" in lines[4] and "**" not in lines[2]  # Human is never bold


def test_plot_stage_evolution(tmp_path):
    history = [{"epoch": 0.0, "stage": "sft", "ep": 70.0, "nc": 96.0, "dac": 95.0, "ttc": 93.0, "pdms": 82.0}]
    for i in range(1, 9):
        stage = "run" if i <= 5 else "walk"
        history.append(
            {"epoch": i / 2, "stage": stage, "ep": 70 + i, "nc": 96 - i / 4, "dac": 95, "ttc": 93, "pdms": 82 + i / 3}
        )
    path = plot_stage_evolution(history, str(tmp_path / "figs" / "evolution.png"), transitions=[("run", 0.0), ("walk", 2.5)])
    assert _is_png(path)
    assert _is_png(plot_stage_evolution(history, str(tmp_path / "no_transitions.png")))
    with pytest.raises(ValueError, match="history"):
        plot_stage_evolution([], str(tmp_path / "x.png"))


def test_plot_bev_panels_custom_draw(tmp_path):
    calls = []

    def draw(ax, scene, plan, label):
        calls.append((scene, label, plan.shape))
        ax.plot(plan[:, 1], plan[:, 0])

    plans = {name: np.cumsum(np.ones((2, 8, 3)), axis=1) for name in ("Human", "SFT", "Run", "Walk")}
    scores = {name: {"pdms": np.array([0.9, 0.5]), "nc": np.array([1.0, 0.0])} for name in plans}
    path = plot_bev_panels(["a", "b"], plans, scores, str(tmp_path / "panels.png"), draw_fn=draw, scene_labels=["A", "B"])
    assert _is_png(path)
    assert [(c[0], c[1]) for c in calls] == [(s, n) for s in "ab" for n in plans]


# ------------------------------------------------------------------------------------------ TensorBoard
def test_log_hparams_writes_hparams_plugin(tmp_path):
    from stable_baselines3.common.logger import configure

    logger = configure(str(tmp_path), ["tensorboard"])
    log_hparams(
        logger, {"planner": "gaussian", "group_size": 8, "beta": 0.04, "net": [256, 256]}, {"hparams/navtest_pdms": 85.0}
    )
    logger.close()
    plugins, tags = _tb_plugins_and_tags(str(tmp_path))
    assert "hparams" in plugins and "hparams/navtest_pdms" in tags
    with pytest.raises(ValueError, match="metrics"):
        log_hparams(logger, {"a": 1}, {})


def test_callbacks_with_grpo(tmp_path):
    from sb3_rtw.grpo import GRPO

    model = GRPO("RunWalkPolicy", TargetEnv(), group_size=4, batch_size=8, seed=0, tensorboard_log=str(tmp_path))
    evaluations = []

    def eval_fn(m):
        obs = np.stack([TargetEnv().reset(seed=s)[0] for s in range(5)])
        evaluations.append(m.num_timesteps)
        return {"pdms": 100.0 * float(np.mean(np.exp(-np.abs(m.predict(obs, deterministic=True)[0] - obs).sum(axis=1))))}

    images = PlanImageCallback(lambda m: np.full((16, 24, 3), 128, np.uint8), every_n_updates=2)
    periodic = PeriodicEvalCallback(eval_fn, eval_freq=64, timesteps_per_epoch=32 * 4, stage_fn=lambda m: "run")
    hparams = HParamsCallback(lambda m: {"hparams/final_pdms": periodic.history[-1]["pdms"]})
    model.learn(5 * 32, callback=[GroupSpreadCallback(), images, periodic, hparams])  # 5 updates of 32 samples
    assert images.n_images == 3  # updates 1, 3, 5
    assert [r["timesteps"] for r in periodic.history] == [0, 64, 128, 160]
    assert periodic.history[0]["epoch"] == 0.0 and periodic.history[-1]["epoch"] == pytest.approx(160 / 128)
    assert all(r["stage"] == "run" for r in periodic.history) and evaluations == [0, 64, 128, 160]
    assert hparams.final_metrics == {"hparams/final_pdms": periodic.history[-1]["pdms"]}
    plugins, tags = _tb_plugins_and_tags(str(tmp_path))
    assert {"images", "hparams"} <= plugins
    assert {"rollout/group_reward_range", "eval/pdms", "images/sampled_plans", "rollout/pdms"} <= tags
    with pytest.raises(ValueError, match="every_n_updates"):
        PlanImageCallback(lambda m: None, every_n_updates=0)
    with pytest.raises(ValueError, match="eval_freq"):
        PeriodicEvalCallback(eval_fn, eval_freq=0)


# ------------------------------------------------------------------------------------------ CLI
def test_cli_bad_input(tmp_path, capsys):
    from sb3_rtw.cli import main
    from sb3_rtw.experiments.demo import DemoConfig
    from sb3_rtw.experiments.training import train_recipe

    with pytest.raises(SystemExit):
        main(["demo", "--planner", "transformer"])
    with pytest.raises(SystemExit):
        main([])
    # a missing file is one line on stderr and exit status 2, as argparse's own errors
    assert main(["eval", str(tmp_path / "missing.zip")]) == 2
    assert "missing.zip" in capsys.readouterr().err
    assert main(["train", "--recipe", "run_then_walk", "--config", str(tmp_path / "none.yaml")]) == 2
    assert "--config" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown key"):
        train_recipe({"planner": "gaussian", "learning_rte": 1e-3}, recipe="run_then_walk")
    with pytest.raises(ValueError, match="run_then_walk"):
        train_recipe({"planner": "gaussian"}, recipe="run_and_jump")
    with pytest.raises(ValueError, match="planner"):
        DemoConfig(planner="transformer")
    with pytest.raises(ValueError, match="group_size"):
        DemoConfig(group_size=1)


def _run_cli(args: list[str], timeout: int) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "sb3_rtw", *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


@pytest.mark.slow
def test_demo_quick_end_to_end(tmp_path):
    out = tmp_path / "demo"
    proc = _run_cli(["demo", "--quick", "--out", str(out), "--no-progress-bar"], timeout=150)
    for name in ("sft.zip", "run_end.zip", "walk_end.zip", "table.md", "evolution.png", "panels.png", "summary.json"):
        assert (out / name).exists(), name
    assert _is_png(str(out / "evolution.png")) and _is_png(str(out / "panels.png"))
    table = (out / "table.md").read_text()
    for row in ("Human", "Constant velocity", "SFT", "Run", "Walk"):
        assert f"| {row} |" in table
    assert "| Method | NC | DAC | EP | TTC | C | PDMS | EPDMS |" in table
    _check_golden(table, GOLDEN_DEMO_TABLE, "table.md of sb3-rtw demo --quick")  # the demo is deterministic
    summary = json.loads((out / "summary.json").read_text())
    assert [name for name, _ in summary["transitions"]] == ["run", "walk"]
    for row in summary["table"].values():
        assert 0.0 <= row["pdms"] <= 100.0
    stages = [r["stage"] for r in summary["history"]]
    assert stages[0] == "sft" and "run" in stages and "walk" in stages
    assert "navtest PDMS, seed 0: SFT" in proc.stdout and "--quick is a smoke test" in proc.stdout
    plugins, tags = _tb_plugins_and_tags(str(out / "tb"))
    assert {"images", "hparams"} <= plugins
    assert {"rollout/pdms", "rollout/nc", "schedule/stage", "eval/pdms", "sft/loss", "rollout/group_reward_range"} <= tags


@pytest.mark.slow
def test_train_and_eval_quick_config(tmp_path):
    out = tmp_path / "train"
    _run_cli(
        ["train", "--recipe", "run_then_walk", "--config", "configs/quick.yaml", "--out", str(out), "--no-progress-bar"], 120
    )
    for name in ("sft.zip", "run_end.zip", "walk_end.zip", "final.zip", "table.md"):
        assert (out / name).exists(), name
    proc = _run_cli(
        ["eval", str(out / "walk_end.zip"), "--suite", "navtest", "--n-scenes", "16", "--out", str(out / "e.md")], 60
    )
    assert "| walk_end |" in proc.stdout and "| Human |" in (out / "e.md").read_text()
