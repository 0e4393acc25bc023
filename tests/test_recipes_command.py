"""``sb3-rtw recipes`` (sb3_rtw.experiments.recipes): budgets, statistics, outputs, and trials as pure functions of
their spec (the same results in this process and in a worker process, stored results reused)."""

from __future__ import annotations

import json
import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from scipy import stats

from sb3_rtw import cli
from sb3_rtw.experiments import recipes as rc
from sb3_rtw.experiments.recipes import trials as trials_module
from sb3_rtw.stages import schedule_timesteps

#: the smallest comparison that runs every row: 1 seed, 2 updates of 4 queries x 2 plans per recipe
TINY = dict(
    seeds=(0,),
    epochs=1.0,
    n_scenes=8,
    curve_scenes=4,
    rl_scenes=8,
    n_envs=8,
    group_size=2,
    batch_size=4,
    minibatch_size=4,
    sft_scenes=40,
    sft_epochs=2,
    sft_batch_size=16,
)


def test_every_recipe_gets_the_same_budget_in_whole_updates():
    config = rc.RecipesConfig()  # 512 scenes / 128 queries: 4 updates per epoch, 20 in 5 epochs
    for epochs in (5.0, 10.0, 2.5):
        for recipe in rc.RECIPE_NAMES:
            stages = config.stages(recipe, epochs)
            total = schedule_timesteps(stages, config.rl_scenes, config.group_size, config.batch_size)
            assert total == round(epochs * 4) * config.batch_size * config.group_size, (recipe, epochs)
    rtw = config.stages("run_then_walk", 5.0)
    assert [(s.name, s.epochs) for s in rtw] == [("run", 3.0), ("walk", 2.0)]
    assert rtw[1].reanchor and rtw[1].reset_optimizer and rtw[1].reward_kwargs == {"delta": 10.0, "eta": 0.2}
    wtr = config.stages("walk_then_run", 5.0)
    assert [(s.name, s.epochs) for s in wtr] == [("walk_1", 0.75), ("walk_2", 0.75), ("walk_3", 0.5), ("run", 3.0)]
    assert [s.reward_kwargs["delta"] for s in wtr[:3]] == [2.5, 5.0, 10.0]
    ablation = rc.RecipesConfig(walk_reward="dac_nc_ttc", reanchor=False, delta=5.0)
    walk = ablation.stages("run_then_walk", 5.0)[1]
    assert walk.reward == "walk_dac_nc_ttc" and not walk.reanchor and walk.reward_kwargs["delta"] == 5.0
    assert ablation.stages("walk_and_run", 5.0)[0].reward_kwargs["safety_terms"] == ("nc", "dac", "ttc")
    with pytest.raises(ValueError, match="walk_reward must be one of"):
        rc.RecipesConfig(walk_reward="ttc")
    with pytest.raises(ValueError, match="seeds must be distinct"):
        rc.RecipesConfig(seeds=(1, 1))
    with pytest.raises(ValueError, match="planner must be one of"):
        rc.RecipesConfig(planner="lidar")


def test_trial_specs_rows_and_keys():
    config = rc.RecipesConfig(seeds=(0, 1), baseline_epochs=10)
    sft, rest = rc.trial_specs(config)
    assert [s.row for s in sft] == ["sft", "sft"]
    rows = {s.row for s in rest}
    assert rows == {*rc.RECIPE_NAMES, "ppo", *(f"{b}_10ep" for b in rc.BASELINES)}
    assert {s.epochs for s in rest if s.row.endswith("_10ep")} == {10}
    assert all(s.init == rc.sft_path(config, s.seed) for s in rest)
    # the SFT does not depend on GRPO's settings; the recipe rows do
    other = rc.RecipesConfig(seeds=(0, 1), baseline_epochs=10, learning_rate=3e-5)
    assert rc.trial_specs(other)[0][0].key() == sft[0].key()
    assert rc.trial_specs(other)[1][0].key() != rest[0].key()
    assert rc.TrialSpec("sft", 0, rc.RecipesConfig(sft_epochs=5)).key() != sft[0].key()


def test_mean_ci95_is_the_t_interval():
    values = [90.0, 91.5, 89.0, 92.0, 90.5]
    mean, ci = rc.mean_ci95(values)
    assert mean == pytest.approx(np.mean(values))
    assert ci == pytest.approx(stats.t.ppf(0.975, 4) * np.std(values, ddof=1) / math.sqrt(5))
    assert rc.mean_ci95([3.0]) == (3.0, None)


def _fake(row: str, seed: int, pdms: float, curve: list[float]) -> dict:
    metrics = {m: 50.0 + seed for m in rc.METRICS} | {"pdms": pdms}
    points = [{"epoch": float(e), "pdms": v, "ep": v - 5, "nc": 99.0} for e, v in enumerate(curve)]
    return {"row": row, "seed": seed, "metrics": metrics, "curve": points, "transitions": [], "seconds": 1.0}


def test_summary_paired_differences_and_fig1_reading(tmp_path):
    results = []
    for seed, bump in ((0, 0.0), (1, 1.0), (2, -1.0)):
        results.append(_fake("sft", seed, 85 + bump, [80 + bump]))
        results.append(_fake("only_run", seed, 86 + bump, [80 + bump, 82 + bump, 84 + bump]))
        results.append(_fake("only_walk_10ep", seed, 87 + bump, [80 + bump, 83 + bump, 84 + bump, 85 + bump, 86 + bump]))
        results.append(_fake("run_then_walk", seed, 90 + bump + 0.5 * seed, [80 + bump, 84 + bump, 88 + bump]))
    config = rc.RecipesConfig(seeds=(0, 1, 2), ppo=False, baseline_epochs=10)
    summary = rc.summarize(results, config)
    assert list(summary["recipes"]) == ["sft", "only_run", "run_then_walk", "only_walk_10ep"]
    pdms = summary["recipes"]["run_then_walk"]["pdms"]
    assert pdms["per_seed"] == {"0": 90.0, "1": 91.5, "2": 90.0}
    assert pdms["mean"] == pytest.approx(90.5) and pdms["ci95"] == pytest.approx(rc.mean_ci95([90, 91.5, 90])[1])
    # paired by seed: the seed offsets cancel
    diff = summary["paired"]["only_run"]["pdms"]
    assert diff["per_seed"] == {"0": 4.0, "1": 4.5, "2": 5.0} and diff["mean"] == pytest.approx(4.5)
    # the best baseline's final curve PDMS is Only Walk's 86 (10 epochs); Run-then-Walk's mean curve crosses it
    # between epoch 1 (84) and 2 (88): at 1.5
    reach = summary["epochs_to_best_baseline"]
    assert reach["baseline"] == "only_walk_10ep" and reach["value"] == pytest.approx(86.0)
    assert reach["run_then_walk_epochs"] == pytest.approx(1.5)
    # the curves' change from each seed's own start (the SFT): the seed offsets cancel there too
    change = summary["curve_changes"]["run_then_walk"]
    assert [p["pdms"] for p in change] == pytest.approx([0.0, 4.0, 8.0]) and change[-1]["pdms_ci95"] == pytest.approx(0.0)
    markdown = rc.recipes_markdown(summary)
    assert "| Run-then-Walk | 51.0 ± " in markdown and "| Only Walk (10 ep) |" in markdown
    assert "+4.5 ± " in markdown and "reaches it after 1.50 epochs" in markdown
    path = rc.plot_recipe_curves(summary, str(tmp_path / "fig.png"))
    assert os.path.getsize(path) > 10_000
    json.dumps(summary)  # JSON-able as it is


def _tiny_config(tmp_path, **overrides) -> rc.RecipesConfig:
    return rc.RecipesConfig(out=str(tmp_path / "recipes"), **{**TINY, **overrides})


def test_run_recipes_end_to_end_and_the_executor_seam(tmp_path, monkeypatch):
    config = _tiny_config(tmp_path)
    summary = rc.run_recipes(config, progress_bar=False, verbose=0)
    assert list(summary["recipes"]) == list(rc.ROWS)
    for row, table in summary["recipes"].items():
        assert set(table) == set(rc.METRICS), row
        assert set(table["pdms"]) == {"mean", "ci95", "per_seed"} and table["pdms"]["ci95"] is None  # one seed
    with open(summary["paths"]["json"]) as f:
        stored = json.load(f)
    assert stored["config"]["seeds"] == [0] and set(stored["recipes"]) == set(rc.ROWS)
    assert os.path.exists(summary["paths"]["markdown"]) and os.path.getsize(summary["paths"]["figure"]) > 10_000
    # every trial starts from its seed's SFT: the first curve point of every row is the SFT's
    sft_point = summary["curves"]["sft"][0]["pdms"]
    assert all(curve[0]["pdms"] == pytest.approx(sft_point) for curve in summary["curves"].values())
    rtw = next(r for r in rc.run_trials(rc.trial_specs(config)[1], progress_bar=False) if r["row"] == "run_then_walk")
    assert [name for name, _ in rtw["transitions"]] == ["run", "walk"]

    # the same trials in a worker process give the same results (bit for bit)
    specs = [s for s in rc.trial_specs(config)[1] if s.row in ("run_then_walk", "ppo")]
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as executor:
        remote = rc.run_trials(specs, executor=executor, progress_bar=False, reuse=False)
    local = rc.run_trials(specs, progress_bar=False)  # reused from the first run
    for a, b in zip(remote, local, strict=True):
        assert a["metrics"] == b["metrics"] and a["curve"] == b["curve"]

    # stored results are reused: nothing runs again
    def fail(spec):
        raise AssertionError(f"ran {spec.row} again")

    monkeypatch.setattr(trials_module, "run_trial", fail)  # where run_trials looks it up
    again = rc.run_recipes(config, progress_bar=False, verbose=0)
    assert again["recipes"] == summary["recipes"]


def test_cli_recipes_options_build_the_config(monkeypatch):
    seen = {}

    def fake_run(config, executor=None, progress_bar=True):
        seen["config"], seen["executor"] = config, executor

    monkeypatch.setattr(rc, "run_recipes", fake_run)
    argv = ["recipes", "--planner", "diffusion", "--seeds", "3", "4", "--epochs", "4", "--baseline-epochs", "10"]
    argv += ["--walk-reward", "dac", "--delta", "5", "--eta", "0.1", "--beta", "0.01", "--no-reanchor", "--no-ppo"]
    assert cli.main(argv) == 0
    config = seen["config"]
    assert (config.planner, config.seeds, config.epochs, config.baseline_epochs) == ("diffusion", (3, 4), 4.0, 10.0)
    assert (config.walk_reward, config.delta, config.eta, config.beta) == ("dac", 5.0, 0.1, 0.01)
    assert not config.reanchor and not config.ppo and seen["executor"] is None
    assert cli.main(["recipes", "--quick"]) == 0
    assert seen["config"] == rc.RecipesConfig.quick(out="runs/recipes_quick")
    assert cli.main(["recipes", "--epochs", "-1"]) == 2
