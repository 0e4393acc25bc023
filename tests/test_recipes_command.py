"""``sb3-rtw recipes`` (sb3_rtw.experiments.recipe_table): budgets, statistics, outputs, and trials as pure functions of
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
from sb3_rtw.experiments import recipe_table as rc
from sb3_rtw.experiments.recipe_table import trials as trials_module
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
        for recipe in rc.ALL_RECIPES:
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
    assert ablation.stages("walk_and_run_mixed", 5.0)[0].reward_kwargs["safety_terms"] == ("nc", "dac", "ttc")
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
    baselines = [b for b in rc.BASELINES if b != "walk_and_run_mixed"]  # the default reading: alternating
    assert rows == {*rc.RECIPE_NAMES, "ppo", *(f"{b}_10ep" for b in baselines)}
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
    assert "| Run-then-Walk | 5 | 51.0 ± " in markdown and "| Only Walk (10 ep) |" in markdown
    assert "+4.5 ± " in markdown and "reaches it after 1.50 epochs" in markdown
    path = rc.plot_recipe_curves(summary, str(tmp_path / "fig.png"))
    assert os.path.getsize(path) > 10_000
    json.dumps(summary)  # JSON-able as it is


def _tiny_config(tmp_path, **overrides) -> rc.RecipesConfig:
    return rc.RecipesConfig(out=str(tmp_path / "recipes"), **{**TINY, **overrides})


def test_run_recipes_end_to_end_and_the_executor_seam(tmp_path, monkeypatch):
    config = _tiny_config(tmp_path)
    summary = rc.run_recipes(config, progress_bar=False, verbose=0)
    assert list(summary["recipes"]) == ["sft", *rc.RECIPE_NAMES, "ppo"]
    for row, table in summary["recipes"].items():
        assert set(table) == set(rc.METRICS), row
        assert set(table["pdms"]) == {"mean", "ci95", "per_seed"} and table["pdms"]["ci95"] is None  # one seed
    with open(summary["paths"]["json"]) as f:
        stored = json.load(f)
    assert stored["config"]["seeds"] == [0] and set(stored["recipes"]) == {"sft", *rc.RECIPE_NAMES, "ppo"}
    # every recipe row records its final KL to SFT, the epochs it trained and Walk's term activity per rollout
    for row in rc.RECIPE_NAMES:
        extras = summary["extras"][row]
        assert extras["kl_to_sft"]["mean"] >= 0.0 and extras["trained_epochs"]["mean"] == pytest.approx(1.0), row
        assert summary["walk_terms"]["rows"][row]
    assert summary["walk_terms"]["start"]["d_E_q0.5"]["mean"] > 0
    assert os.path.getsize(summary["paths"]["radar"]) > 10_000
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


def test_protocols_readings_and_run_stop_build_the_rows():
    paper = rc.RecipesConfig(protocol="paper", walk_and_run="both")
    assert paper.recipe_names() == rc.ALL_RECIPES
    epochs = {s.row: s.epochs for s in rc.trial_specs(paper)[1] if s.seed == 0}
    assert epochs == {
        "only_run": 3.0,
        "only_walk": 10.0,
        "walk_and_run": 10.0,
        "walk_and_run_mixed": 10.0,
        "walk_then_run": 10.0,
        "run_then_walk": 5.0,
        "ppo": 5.0,
    }
    # Only Run under the paper protocol is Run-then-Walk's Run phase: the same stages, the same updates
    assert [(s.name, s.epochs) for s in paper.stages("only_run", 3.0)] == [("run", 3.0)]
    assert paper.stages("run_then_walk", 5.0)[0].epochs == 3.0
    assert rc.RecipesConfig(walk_and_run="mixed").recipe_names() == (
        "only_run", "only_walk", "walk_and_run_mixed", "walk_then_run", "run_then_walk",
    )  # fmt: skip
    # the alternating reading: Run and Walk epochs in turn, one KL reference and one optimizer, 3 + 2 at 5 epochs
    alternating = rc.RecipesConfig().stages("walk_and_run", 5.0)
    assert [(s.name, s.epochs) for s in alternating] == [
        ("run_1", 1.0), ("walk_1", 1.0), ("run_2", 1.0), ("walk_2", 1.0), ("run_3", 1.0),
    ]  # fmt: skip
    assert not any(s.reanchor or s.resets_optimizer for s in alternating)
    assert [s.reward for s in alternating[:2]] == ["run", "walk"]
    assert alternating[1].reward_kwargs == {"delta": 10.0, "eta": 0.2}
    half = rc.RecipesConfig(walk_and_run_period=0.5).stages("walk_and_run", 2.5)  # 4 updates per epoch: 2 per stage
    assert [s.epochs for s in half] == [0.5] * 5
    # the EP-plateau stop applies to Run-then-Walk's Run stage only
    plateau = rc.RecipesConfig(run_stop="plateau")
    assert plateau.switch("run_then_walk").metric == "rollout/ep" and plateau.switch("only_run") == "fixed"
    assert rc.RecipesConfig().switch("run_then_walk") == "fixed"
    # options that only pick rows leave the other rows' stored results valid; the ones a row trains with do not
    base = {s.row: s.key() for s in rc.trial_specs(rc.RecipesConfig())[1]}
    both = {s.row: s.key() for s in rc.trial_specs(rc.RecipesConfig(walk_and_run="both"))[1]}
    assert all(both[row] == key for row, key in base.items())
    stop = {s.row: s.key() for s in rc.trial_specs(plateau)[1]}
    assert [row for row in base if stop[row] != base[row]] == ["run_then_walk"]
    for name, value in (("protocol", "table5"), ("walk_and_run", "sum"), ("run_stop", "ep")):
        with pytest.raises(ValueError, match=f"{name} must be one of"):
            rc.RecipesConfig(**{name: value})


def test_fig1_reading_counts_from_the_first_update_and_says_when_nothing_improves_on_sft():
    def curves(**finals):
        return {row: [{"epoch": 0.0, "pdms": 90.0}, {"epoch": 1.0, "pdms": 90.0 + d / 2}, {"epoch": 2.0, "pdms": 90.0 + d}]
                for row, d in finals.items()}  # fmt: skip

    # every baseline ends below SFT (90): none is a target, so Run-then-Walk "reaches" nothing at epoch 0
    reach = rc.epochs_to_best_baseline(curves(only_run=-4.0, only_walk=-1.0, run_then_walk=-2.0))
    assert reach["baseline"] is None and reach["run_then_walk_epochs"] is None and reach["improves_on_sft"] == []
    # Run-then-Walk improves, no baseline does
    reach = rc.epochs_to_best_baseline(curves(only_run=-4.0, only_walk=0.0, run_then_walk=2.0))
    assert reach["baseline"] is None and reach["improves_on_sft"] == ["run_then_walk"]
    # a baseline that improves on SFT is the target, reached after the first update (never at epoch 0)
    reach = rc.epochs_to_best_baseline(curves(only_run=-4.0, only_walk=1.0, run_then_walk=2.0))
    assert reach["baseline"] == "only_walk" and reach["run_then_walk_epochs"] == pytest.approx(1.0)
    results = []
    for seed in (0, 1):
        for row, drop in (("sft", 0.0), ("only_run", -3.0), ("run_then_walk", -1.0)):
            results.append(_fake(row, seed, 90 + drop, [90.0, 90.0 + drop]))
    summary = rc.summarize(results, rc.RecipesConfig(seeds=(0, 1), ppo=False))
    markdown = rc.recipes_markdown(summary)
    assert "no recipe improves on SFT" in markdown and "reaches it after" not in markdown
    assert summary["versus_sft"]["only_run"]["pdms"]["mean"] == pytest.approx(-3.0)  # each row minus SFT, by seed
    assert "Each row minus SFT" in markdown


def test_sweep_shares_sft_and_reads_the_regime(tmp_path, monkeypatch):
    from sb3_rtw.experiments.recipe_table import sweep as sweep_module

    calls = []

    def fake_run(config, executor=None, progress_bar=True, verbose=1):
        calls.append(config)
        sft = os.path.dirname(rc.sft_path(config, 0))
        assert os.path.isdir(sft) == (len(calls) > 1)  # the first table's SFT folder was copied in
        os.makedirs(sft, exist_ok=True)
        drop = -5.0 if config.learning_rate > 5e-6 else 0.5  # Only Run collapses at the larger rate
        results = []
        for seed in (0, 1):
            results += [_fake("sft", seed, 90.0, [90.0]), _fake("only_run", seed, 90.0 + drop + seed, [90.0, 90.0 + drop])]
            results.append(_fake("run_then_walk", seed, 89.0 + seed, [90.0, 89.0]))
        return rc.summarize(results, config)

    monkeypatch.setattr(sweep_module, "run_recipes", fake_run)
    config = rc.RecipesConfig(seeds=(0, 1), ppo=False, out=str(tmp_path / "sweep"))
    result = rc.run_sweep(config, "learning_rate", [1e-6, 1e-5], progress_bar=False, verbose=0)
    assert [c.learning_rate for c in calls] == [1e-6, 1e-5]
    assert [c.out for c in calls] == [
        str(tmp_path / "sweep" / "learning_rate_1e-06"),
        str(tmp_path / "sweep" / "learning_rate_1e-05"),
    ]
    regime = rc.regime_reading(result)
    assert [entry["value"] for entry in regime] == ["1e-05"] and not regime[0]["significant"]
    assert [row for row, _ in regime[0]["order"]] == ["sft", "run_then_walk", "only_run"]
    markdown = open(result["paths"]["markdown"]).read()
    assert "At learning_rate 1e-05 Only Run's PDMS change from SFT is -4.5 ± 6.4, an interval including 0" in markdown
    significant = {**regime[0], "significant": True, "only_run_minus_sft": {"mean": -7.0, "ci95": 1.4}}
    assert rc.regime_sentence("learning_rate", significant).startswith(
        "At learning_rate 1e-05 Only Run loses PDMS to SFT (-7.0 ± 1.4), the paper's regime; the rows by mean PDMS: SFT 90.0"
    )
    assert "SFT 90.0 > Run-then-Walk 89.5 > Only Run 85.5" in markdown
    assert os.path.getsize(result["paths"]["figure"]) > 10_000
    with pytest.raises(ValueError, match="at least two distinct values"):
        rc.run_sweep(config, "delta", [5.0])
    with pytest.raises(ValueError, match="option must be one of"):
        rc.run_sweep(config, "beta", [0.0, 1.0])


def test_cli_quick_with_each_new_option(monkeypatch):
    seen = {}

    def fake_run(config, executor=None, progress_bar=True):
        seen["config"] = config

    def fake_sweep(config, option, values, executor=None, progress_bar=True):
        seen["sweep"] = (config, option, values)

    monkeypatch.setattr(rc, "run_recipes", fake_run)
    monkeypatch.setattr(rc, "run_sweep", fake_sweep)
    for option, value, field, expected in (
        ("--protocol", "paper", "protocol", "paper"),
        ("--run-stop", "plateau", "run_stop", "plateau"),
        ("--walk-and-run", "both", "walk_and_run", "both"),
        ("--walk-delta", "2.5", "delta", 2.5),
        ("--delta", "5", "delta", 5.0),
        ("--learning-rate", "1e-5", "learning_rate", 1e-5),
    ):
        assert cli.main(["recipes", "--quick", option, value]) == 0, option
        assert getattr(seen["config"], field) == expected and seen["config"].seeds == (0, 1), option
    assert cli.main(["recipes", "--quick", "--learning-rate", "1e-6", "1e-5", "1e-4", "--no-ppo"]) == 0
    config, option, values = seen["sweep"]
    assert (option, values, config.ppo, config.rl_scenes) == ("learning_rate", [1e-6, 1e-5, 1e-4], False, 64)
    assert cli.main(["recipes", "--quick", "--walk-delta", "2.5", "5", "10"]) == 0
    assert seen["sweep"][1:] == ("delta", [2.5, 5.0, 10.0])
    assert cli.main(["recipes", "--quick", "--learning-rate", "1e-6", "1e-5", "--delta", "2.5", "5"]) == 2
    assert cli.main(["recipes", "--quick", "--learning-rate", "1e-6", "-1"]) == 2
    with pytest.raises(SystemExit) as error:  # argparse's own usage error
        cli.main(["recipes", "--quick", "--protocol", "table5"])
    assert error.value.code == 2


def test_quick_run_with_every_option_end_to_end(tmp_path):
    """The tiny comparison with the paper protocol, both Walk-and-Run readings and the EP-plateau Run stop."""
    config = _tiny_config(tmp_path, epochs=2.5, ppo=False, protocol="paper", walk_and_run="both", run_stop="plateau")
    summary = rc.run_recipes(config, progress_bar=False, verbose=0)
    assert list(summary["recipes"]) == ["sft", *rc.ALL_RECIPES]
    trained = {row: extras["trained_epochs"]["mean"] for row, extras in summary["extras"].items() if extras}
    # 2 updates per epoch; paper budgets scaled by 2.5 / 5: Only Run 1.5, the other baselines 5, Run-then-Walk 2.5 at most
    assert trained["only_run"] == pytest.approx(1.5) and trained["walk_then_run"] == pytest.approx(5.0)
    assert 1.5 <= trained["run_then_walk"] <= 2.5
    markdown = open(summary["paths"]["markdown"]).read()
    assert "protocol paper" in markdown and "≈ Only Run by construction" in markdown and "KL to SFT" in markdown
    assert "Run stopped on an EP plateau" in markdown and "k >= 1 @ 2.5 m" in markdown
