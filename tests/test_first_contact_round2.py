"""Regressions of what a new user hit in sb3-rtw 0.2 (issue 23, "first contact, second round"), each of which failed
on the code before its fix: ``demo --resume``'s summary, what ``init:`` means, one-line errors (exit status 2) for
eval / train / recipes mistakes, an empty config, ``rtw_drive``'s submodules, loading another head's policy file,
the demo's verdict, the eval progress bar and Ctrl-C's one line."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from train_configs import TINY
from train_configs import write_config as _write

from sb3_rtw.cli import main

ROOT = os.path.normpath(os.path.join(os.path.dirname(__file__), ".."))


def _tiny_demo(out, **overrides):
    from sb3_rtw.experiments.demo import DemoConfig

    values = dict(
        out=str(out), n_envs=8, sft_scenes=20, sft_epochs=1, sft_batch_size=16, rl_scenes=16, run_epochs=1, walk_epochs=1,
        group_size=2, batch_size=8, eval_scenes=4, evals_per_epoch=1, final_scenes=4, panel_scenes=1, image_every=100,
        policy_kwargs={"net_arch": [16]},
    )  # fmt: skip
    values.update(overrides)
    return DemoConfig.quick(**values)  # the --quick flavour (smoke_test) with even smaller budgets


# ------------------------------------------------------------------ item 1 and the verdict: demo --resume's summary
def test_demo_resume_prints_its_summary_and_the_verdict_says_what_was_measured(tmp_path, capsys):
    from sb3_rtw.experiments.demo import DemoConfig, run_demo

    out = tmp_path / "demo"
    run_demo(_tiny_demo(out), progress_bar=False, verbose=0)
    capsys.readouterr()
    # a resumed run (here: of a finished one) has no SFT timing; its summary used to raise KeyError: 'sft'
    summary = run_demo(DemoConfig.load(str(out)), progress_bar=False, verbose=1, resume=True)
    printed = capsys.readouterr().out
    assert "sft" not in summary["timings"] and "resumed: SFT ran before" in printed
    pdms = {name: summary["table"][name]["pdms"] for name in ("SFT", "Run", "Walk")}
    line = next(line for line in printed.splitlines() if line.startswith("navtest PDMS, seed 0:"))
    assert f"SFT {pdms['SFT']:.1f}, Run {pdms['Run']:.1f}, Walk {pdms['Walk']:.1f}" in line
    assert "beats" not in line and "does not beat" not in line  # one seed is no verdict
    assert "--quick is a smoke test" in line  # the smoke-test flag is kept by --resume (demo_config.json)


def test_the_summary_of_a_run_resumed_after_sft_has_no_sft_timing(tmp_path, capsys):
    from sb3_rtw.experiments.demo import DemoConfig, _DemoRun, _print_summary

    run = _DemoRun(DemoConfig.quick(out=str(tmp_path)), verbose=0)
    names = ("table", "evolution", "panels", "summary", "sft", "run_end", "walk_end")
    run.paths = {name: f"{name}.out" for name in names}
    run.timings = {"run_walk": 12.0, "report": 3.0, "total": 16.0}  # what an interrupted then resumed run records
    rows = {name: {"pdms": 50.0} for name in ("SFT", "Run", "Walk")}
    _print_summary(run, rows, "| table |", 4)  # used to raise KeyError: 'sft'
    printed = capsys.readouterr().out
    assert "total 16s (run_walk 12s, report 3s; resumed: SFT ran before)" in printed and "  run_end    run_end.out" in printed


def test_the_verdict_of_a_full_budget_points_to_the_seeds_table():
    from sb3_rtw.experiments.demo import DemoConfig, verdict

    rows = {"SFT": {"pdms": 91.5}, "Run": {"pdms": 91.8}, "Walk": {"pdms": 91.9}}
    line = verdict(rows, DemoConfig())
    assert "Walk - Run +0.1, Walk - SFT +0.4" in line and "sb3-rtw recipes" in line and "smoke" not in line
    same = {name: {"pdms": 80.0} for name in ("SFT", "Run", "Walk")}
    assert "left SFT's PDMS unchanged" in verdict(same, DemoConfig.quick())


# ------------------------------------------------------------------------- item 2: what init: in a train config means


def _state(module) -> dict:
    return {k: v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}


def test_init_starts_a_fresh_schedule_from_the_weights_which_are_the_kl_reference(tmp_path, recwarn):
    from sb3_rtw.experiments.training import train_recipe
    from sb3_rtw.grpo import GRPO

    first = tmp_path / "first"
    train_recipe({**TINY, "out": str(first)}, recipe="run_then_walk", progress_bar=False, verbose=0)
    init = first / "walk_end.zip"  # a finished schedule; its KL reference (the Run checkpoint) differs from its policy
    start = GRPO.load(str(init), device="cpu")
    assert start.schedule_state["done"]
    assert any(
        not np.array_equal(a, b) for a, b in zip(_state(start.policy).values(), _state(start.ref_policy).values(), strict=True)
    )

    second = tmp_path / "second"
    config = {**{k: v for k, v in TINY.items() if k != "policy_kwargs"}, "init": str(init), "out": str(second)}
    result = train_recipe(config, recipe="run_then_walk", progress_bar=False, verbose=0)
    # the whole schedule ran from timestep 0 (it used to take over the finished one and skip Run)
    assert result["transitions"] == [("run", 0), ("walk", 2 * 64)] and result["num_timesteps"] == 4 * 64
    assert (second / "run_end.zip").is_file() and (second / "walk_end.zip").is_file()
    assert not [w for w in recwarn if "differs from the starting policy" in str(w.message)]
    assert not [w for w in recwarn if "schedule_state holds" in str(w.message)]
    # Run's KL reference is the init policy (the network is the init model's: policy_kwargs came from the zip)
    run_end = GRPO.load(str(second / "run_end.zip"), device="cpu")
    for key, value in _state(start.policy).items():
        np.testing.assert_array_equal(_state(run_end.ref_policy)[key], value)
    assert run_end.policy_kwargs["net_arch"] == [16]


def _rtw_zip(path, policy: str = "RunWalkPolicy") -> str:
    import rtw_drive

    from sb3_rtw.grpo import GRPO

    env = rtw_drive.DrivingVecEnv(2, scenes=rtw_drive.make_scenes("train", range(2)))
    kwargs = {"net_arch": [8]}
    GRPO(policy, env, group_size=2, batch_size=2, policy_kwargs=kwargs).save(str(path))
    env.close()
    return str(path)


def test_init_of_another_planner_or_together_with_sft_is_one_line(tmp_path, capsys):
    token = _rtw_zip(tmp_path / "token.zip", "TokenPolicy")
    config = {**TINY, "init": token}
    assert main(["train", "--recipe", "run_then_walk", "--config", _write(tmp_path / "a.yaml", config)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "init:" in err and "token head" in err and "set planner: token" in err
    both = {**TINY, "planner": "token", "init": token, "sft": {"scenes": 20, "epochs": 1}, "policy_kwargs": None}
    assert main(["train", "--recipe", "run_then_walk", "--config", _write(tmp_path / "b.yaml", both)]) == 2
    assert "give init or the sft section, not both" in capsys.readouterr().err


# ------------------------------------------------------------------ item 3: user mistakes are one line, exit status 2
@pytest.fixture(scope="module")
def zips(tmp_path_factory):
    """Model files a user may pass to sb3-rtw eval by mistake, and a good one."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_rtw.grpo import GRPO

    folder = tmp_path_factory.mktemp("zips")
    good = _rtw_zip(folder / "good.zip")
    data = open(good, "rb").read()
    (folder / "truncated.zip").write_bytes(data[: len(data) // 2])
    (folder / "garbage.zip").write_bytes(b"not a zip at all\n" * 8)
    PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16, policy_kwargs={"net_arch": [8]}).save(str(folder / "ppo.zip"))
    cartpole = make_vec_env("CartPole-v1", 2)
    GRPO("RunWalkPolicy", cartpole, group_size=2, batch_size=2, policy_kwargs={"net_arch": [8]}).save(str(folder / "cp.zip"))
    return folder


@pytest.mark.parametrize(
    "args, says",
    [
        (["garbage.zip"], "not a zip file"),
        (["truncated.zip"], "truncated"),
        (["ppo.zip"], "holds a ActorCriticPolicy model, not a GRPO planner"),
        (["cp.zip"], "was trained on observations"),
        (["good.zip", "--suite", "navtset"], "--suite: must be one of 'train', 'navtest', 'navhard', got 'navtset' (did you"),
        (["good.zip", "--n-scenes", "0"], "--n-scenes: must be a number of scenes in [1, 1024]"),
        (["good.zip", "--n-scenes", "-3"], "got -3"),
    ],
)
def test_eval_mistakes_are_one_line_exit_2(zips, capsys, args, says):
    assert main(["eval", str(zips / args[0]), *args[1:], "--no-progress-bar"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sb3-rtw eval: ") and len(err.splitlines()) == 1 and says in err, err


def test_train_device_typo_and_recipes_scene_count_are_checked_before_any_work(tmp_path, capsys):
    train = ["train", "--recipe", "run_then_walk", "--config"]
    assert main([*train, _write(tmp_path / "tiny.yaml", TINY), "--device", "cdua", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--device: must be auto or a torch device" in err and "did you mean 'cuda'?" in err
    assert not (tmp_path / "o").exists()
    assert main([*train, _write(tmp_path / "d.yaml", {**TINY, "device": "cdua"})]) == 2
    assert "device: must be auto or a torch device" in capsys.readouterr().err
    out = tmp_path / "recipes"
    assert main(["recipes", "--quick", "--seeds", "0", "--n-scenes", "0", "--out", str(out), "--no-progress-bar"]) == 2
    assert "--n-scenes: must be a number of scenes in [1, 1024]" in capsys.readouterr().err
    assert not out.exists()  # refused before SFT ran


# ------------------------------------------------------------------------------------------ item 4: an empty config
@pytest.mark.parametrize("text", ["", "# nothing yet\n", "planner: gaussian\nseed: 0\n", "recipe:\n  name: run_then_walk\n"])
def test_an_empty_or_all_default_config_is_refused(tmp_path, capsys, text):
    path = tmp_path / "e.yaml"
    path.write_text(text)
    assert main(["train", "--recipe", "run_then_walk", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "from a random policy" in err and "configs/run_then_walk.yaml" in err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------- item 5: rtw_drive's submodules are attributes
def test_every_public_submodule_is_an_attribute_of_a_fresh_rtw_drive():
    import pkgutil

    import rtw_drive

    public = {m.name for m in pkgutil.iter_modules(rtw_drive.__path__) if not m.name.startswith("_")}
    code = (
        "import rtw_drive, types\n"
        f"for name in {sorted(public)!r}:\n"
        "    assert isinstance(getattr(rtw_drive, name), types.ModuleType), name\n"
        "assert callable(rtw_drive.evaluation.constant_velocity_planner) and rtw_drive.observation.OBS_DIM > 0\n"
        "assert 'evaluation' in dir(rtw_drive)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert public <= set(rtw_drive.SUBMODULES), public - set(rtw_drive.SUBMODULES)
    with pytest.raises(AttributeError, match="no attribute 'evaluations'"):
        rtw_drive.evaluations  # noqa: B018


# ------------------------------------------------------------------------ item 7: another head's policy file
def test_loading_another_heads_policy_file_names_the_head_and_the_class(tmp_path):
    from gymnasium import spaces

    from sb3_rtw.policies import DiffusionTrajectoryPolicy, RunWalkPolicy, TokenTrajectoryPolicy

    obs, act = spaces.Box(-1, 1, (4,), np.float32), spaces.Box(-1, 1, (8, 3), np.float32)
    heads = {RunWalkPolicy: "Gaussian", TokenTrajectoryPolicy: "token", DiffusionTrajectoryPolicy: "diffusion"}
    for head in heads:
        head(obs, act, lambda _: 1e-3, net_arch=[8]).save(str(tmp_path / f"{head.__name__}.pt"))
    for cls in heads:
        for saved, kind in heads.items():
            path = str(tmp_path / f"{saved.__name__}.pt")
            if cls is saved:
                assert type(cls.load(path)) is cls
                continue
            says = f"holds the {kind} head \\({saved.__name__}.*load it with {saved.__name__}.load"
            with pytest.raises(ValueError, match=says):
                cls.load(path)
    _rtw_zip(tmp_path / "model.zip")
    with pytest.raises(ValueError, match=r"is a model zip .*GRPO\.load"):
        RunWalkPolicy.load(str(tmp_path / "model.zip"))


# ----------------------------------------------------- item 8: the eval progress bar counts scenes; Ctrl-C's one line
def test_the_eval_progress_bar_counts_scenes(zips, capsys):
    assert main(["eval", str(zips / "good.zip"), "--n-scenes", "3"]) == 0
    err = capsys.readouterr().err
    assert "3/3" in err and "12/12" not in err, err[-2000:]


def test_the_first_ctrl_c_prints_nothing_the_command_prints_one_line(capsys):
    import signal
    import time

    from sb3_rtw.experiments.checkpoints import graceful_interrupt

    with graceful_interrupt() as flag:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
    assert flag.requested and capsys.readouterr().err == ""


# --------------------------------------------------------------------------------------------- stale figures
def test_the_docs_state_the_observation_size_and_the_help_no_machine_independence():
    from rtw_drive.observation import OBS_DIM

    from sb3_rtw.cli import build_parser

    with open(os.path.join(ROOT, "docs", "run_then_walk.md")) as f:
        text = f.read()
    import re

    sizes = {int(n) for n in re.findall(r"(\d+)-number vector observation", text)}
    assert sizes == {OBS_DIM}, sizes
    demo = build_parser()._subparsers._group_actions[0].choices["demo"].format_help()
    assert "any machine" not in demo and "same on this machine" in " ".join(demo.split())


def test_train_config_takes_every_grpo_loss_type():
    """The config schema's loss types are GRPO's own (``dapo`` was refused by a copy of the old list)."""
    from sb3_rtw.experiments.config import validate_train_config
    from sb3_rtw.grpo_params import LOSS_TYPES

    for loss_type in LOSS_TYPES:
        config = {"recipe": {"name": "only_run"}, "sft": {"epochs": 1}, "grpo": {"loss_type": loss_type}}
        assert validate_train_config(config)["grpo"]["loss_type"] == loss_type
