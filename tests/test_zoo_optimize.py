"""rl-zoo3 beyond training (issue 12, item 6): ``-optimize`` has a sampler for grpo, and ``enjoy`` finds grpo,
both through ``examples/train_zoo.py`` and through rl-zoo3's own ``python -m rl_zoo3.enjoy`` (the plugin module
``examples/zoo_plugin/custom_envs.py`` on the path)."""

from __future__ import annotations

import glob
import importlib.util
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLE = os.path.join(ROOT, "examples", "train_zoo.py")

pytest.importorskip("rl_zoo3")
pytest.importorskip("optuna")


def _example():
    spec = importlib.util.spec_from_file_location("train_zoo", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_optimize_samples_grpo_hyperparameters(tmp_path, monkeypatch):
    pytest.importorskip("pandas")  # rl-zoo3 writes the study's report with pandas
    monkeypatch.setattr(sys, "argv", [EXAMPLE])
    _example().main(["--algo", "grpo", "--env", "CartPole-v1", "-n", "400", "-f", str(tmp_path), "--seed", "0",
                     "-optimize", "--n-trials", "2", "--sampler", "random", "--pruner", "none", "--n-evaluations", "1",
                     "--eval-episodes", "2", "--no-optim-plots"])  # fmt: skip
    import pandas as pd

    (report,) = glob.glob(str(tmp_path / "grpo" / "report_CartPole-v1_2-trials-400-*.csv"))
    trials = pd.read_csv(report)
    assert len(trials) == 2 and (trials["state"] == "COMPLETE").all()
    assert {"params_group_size", "params_batch_size", "params_learning_rate", "params_beta"} <= set(trials.columns)


def test_enjoy_finds_grpo(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", [EXAMPLE])
    example = _example()
    example.main(["--algo", "grpo", "--env", "CartPole-v1", "-n", "200", "-f", str(tmp_path), "--seed", "0",
                  "--eval-freq", "-1"])  # fmt: skip
    assert (tmp_path / "grpo" / "CartPole-v1_1" / "CartPole-v1.zip").exists()
    enjoy = ["--algo", "grpo", "--env", "CartPole-v1", "-f", str(tmp_path), "-n", "20", "--no-render"]
    example.main(["enjoy", *enjoy])  # in-process, through the example
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.path.join(ROOT, "examples", "zoo_plugin")}
    command = [sys.executable, "-m", "rl_zoo3.enjoy", *enjoy]
    proc = subprocess.run(command, env=env, cwd=str(tmp_path), capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "CartPole-v1.zip" in proc.stdout
