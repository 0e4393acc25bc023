"""rl-zoo3 integration: examples/train_zoo.py registers GRPO in rl_zoo3.ALGOS and trains from grpo.yml."""

from __future__ import annotations

import importlib.util
import os
import sys

import pytest
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLE = os.path.join(ROOT, "examples", "train_zoo.py")
HYPERPARAMS = os.path.join(ROOT, "examples", "hyperparams", "grpo.yml")


def _load_example():
    spec = importlib.util.spec_from_file_location("train_zoo", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_hyperparams_cover_cartpole_and_rtw_drive() -> None:
    with open(HYPERPARAMS) as f:
        hyperparams = yaml.safe_load(f)
    assert {"CartPole-v1", "rtw_drive/Train-v0"} <= set(hyperparams)
    import inspect

    from sb3_rtw import GRPO

    allowed = set(inspect.signature(GRPO.__init__).parameters) | {"n_envs", "n_timesteps", "normalize"}
    for env_id, params in hyperparams.items():
        assert set(params) <= allowed, (env_id, set(params) - allowed)


def test_zoo_trains_grpo_on_cartpole(tmp_path, monkeypatch) -> None:
    import rl_zoo3

    module = _load_example()
    monkeypatch.setattr(sys, "argv", [EXAMPLE])
    module.main(["--algo", "grpo", "--env", "CartPole-v1", "-n", "600", "-f", str(tmp_path), "--seed", "0",
                 "--eval-freq", "-1", "--n-eval-envs", "1"])  # fmt: skip
    assert rl_zoo3.ALGOS["grpo"].__name__ == "GRPO"
    run_dir = tmp_path / "grpo" / "CartPole-v1_1"
    assert (run_dir / "CartPole-v1.zip").exists()
    from sb3_rtw import GRPO

    model = GRPO.load(run_dir / "CartPole-v1.zip")
    assert (model.group_size, model.batch_size, model.n_epochs) == (16, 1, 10)


def test_zoo_trains_grpo_on_rtw_drive(tmp_path, monkeypatch) -> None:
    pytest.importorskip("rtw_drive.scenes.generator", reason="rtw_drive's scene generator (H-gen) is not available yet")
    module = _load_example()
    monkeypatch.setattr(sys, "argv", [EXAMPLE])
    module.main(["--algo", "grpo", "--env", "rtw_drive/Train-v0", "-n", "64", "-f", str(tmp_path), "--seed", "0",
                 "--eval-freq", "-1", "-params", "n_envs:8", "batch_size:4"])  # fmt: skip
    assert (tmp_path / "grpo" / "rtw_drive-Train-v0_1" / "rtw_drive-Train-v0.zip").exists()
