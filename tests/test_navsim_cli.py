"""``sb3-rtw train --scenes`` and ``sb3-rtw eval --scenes --csv`` on the fixture's NAVSIM metric caches, end to end
(a tiny budget), and the config key ``scenes``."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_rtw.experiments.config import ConfigError, validate_train_config

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data" / "navsim"
CONFIG = """planner: gaussian
seed: 0
env: {n_envs: 8, scenes: 16}
sft: {scenes: 24, epochs: 2, batch_size: 32, learning_rate: 1.0e-3}
recipe: {run_epochs: 1, walk_epochs: 1}
grpo: {group_size: 4, batch_size: 8, learning_rate: 1.0e-4}
policy_kwargs: {net_arch: [32, 32], action_scale: box, log_std_init: -2.0}
eval: {n_scenes: 8}
"""


def _run(args: list[str], tmp_path: Path, timeout: int, status: int = 0) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1", "RTW_DRIVE_CACHE_DIR": str(tmp_path / "store")}
    proc = subprocess.run(
        [sys.executable, "-m", "sb3_rtw", *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == status, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def test_config_key_scenes_is_checked():
    # (a config must also say what to train: one that sets only scenes and a recipe name is refused as empty)
    config = {"scenes": "x/metadata.csv", "recipe": {"name": "only_run"}, "sft": {"epochs": 1}}
    assert validate_train_config(config)["scenes"] == "x/metadata.csv"
    with pytest.raises(ConfigError, match=r"scenes: "):
        validate_train_config({**config, "scenes": 3})


@pytest.mark.slow
def test_train_and_eval_on_navsim_caches(tmp_path):
    config = tmp_path / "navsim.yaml"
    config.write_text(CONFIG)
    # a metadata CSV of 24 of the fixture's v2 caches (absolute paths, as NAVSIM writes them)
    listed = (DATA / "v2" / "metadata" / "v2_metadata_node_0.csv").read_text().split()[1:25]
    caches = tmp_path / "metric_cache" / "metadata" / "navsim_24.csv"
    caches.parent.mkdir(parents=True)
    caches.write_text("file_name\n" + "".join(f"{DATA / p}\n" for p in listed))
    out = tmp_path / "run"
    args = ["train", "--recipe", "run_then_walk", "--config", str(config), "--scenes", str(caches), "--out", str(out)]
    proc = _run([*args, "--no-progress-bar"], tmp_path, 240)
    for name in ("sft.zip", "run_end.zip", "walk_end.zip", "final.zip", "table.md"):
        assert (out / name).exists(), name
    assert "scenes:" in (out / "config.yaml").read_text() and str(caches) in (out / "config.yaml").read_text()
    assert "| run_then_walk |" in proc.stdout
    table = tmp_path / "scores.csv"
    args = ["eval", str(out / "final.zip"), "--scenes", str(caches), "--n-scenes", "8", "--csv", str(table)]
    proc = _run([*args, "--no-progress-bar"], tmp_path, 120)
    assert "| final |" in proc.stdout
    with open(table, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 + 1 and rows[-1]["token"] == "average"
    assert [r["token"] for r in rows[:-1]] == [Path(p).parent.name for p in listed[:8]]
    assert list(rows[0]) == [
        "token", "valid", "no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
        "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort",
        "multiplicative_metrics_prod", "score",
    ]  # fmt: skip
    scores = [float(r["score"]) for r in rows[:-1]]
    assert all(0.0 <= s <= 1.0 for s in scores)
    assert abs(float(rows[-1]["score"]) - sum(scores) / len(scores)) < 1e-9
    # a bad path: one line naming it, exit status 2
    proc = _run(["eval", str(out / "final.zip"), "--scenes", str(tmp_path / "none")], tmp_path, 60, status=2)
    assert "no such file or folder" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
