"""CommonRoad import on the real scenario files of ../shared/data/commonroad."""

from __future__ import annotations

import json
import os
import shutil
import warnings

import numpy as np
import pytest

pytest.importorskip("commonroad", reason="commonroad-io (extra [commonroad]) is not installed")

import rtw_drive
from conftest import SHARED_DATA
from rtw_drive.scenes.commonroad import CommonRoadImportError, load_commonroad
from rtw_drive.scenes.scene import N_PAST, N_STATES, Scene

CR_DIR = os.path.join(SHARED_DATA, "commonroad")
if not os.path.isdir(CR_DIR):
    pytest.skip(f"CommonRoad test data not found at {CR_DIR} (set RTW_SHARED_DATA)", allow_module_level=True)

US101 = os.path.join(CR_DIR, "USA_US101-4_1_T-1.xml")
PEACH = os.path.join(CR_DIR, "USA_Peach-4_8_T-1.xml")
A9 = os.path.join(CR_DIR, "DEU_A9-3_1_T-1.xml")
ANGLET = os.path.join(CR_DIR, "FRA_Anglet-1_1_T-1.xml")
LANKER = os.path.join(CR_DIR, "USA_Lanker-1_1_T-1.xml")


@pytest.fixture(scope="module")
def us101() -> list[Scene]:
    return load_commonroad(US101)


@pytest.fixture(scope="module")
def peach() -> list[Scene]:
    return load_commonroad(PEACH)


def test_queries_are_valid_scenes(us101: list[Scene]) -> None:
    assert len(us101) >= 30
    for scene in us101:
        scene.validate()
        assert scene.human_states.shape == (N_STATES, 4)
        assert scene.ego.past_poses.shape == (N_PAST, 3)
        assert scene.metadata["history_s"] == pytest.approx(1.5)
        # the human plan starts at the ego and never drives backwards (queued NGSIM cars jitter by centimetres)
        assert scene.human_plan[0, 0] > -0.1
        assert np.all(np.diff(scene.human_plan[:, 0]) > -0.1)
        assert np.all(np.isfinite(scene.route_centerline))
    ids = [s.scene_id for s in us101]
    assert len(set(ids)) == len(ids)


def test_json_round_trip(us101: list[Scene]) -> None:
    scene = us101[0]
    again = Scene.from_json(json.dumps(scene.to_dict()))
    assert again.to_dict() == scene.to_dict()


def test_ego_follows_its_logged_track_and_others_replay(us101: list[Scene]) -> None:
    scene = us101[0]
    speeds = np.linalg.norm(np.diff(scene.human_states[:, :2], axis=0), axis=1) / 0.1
    np.testing.assert_allclose(speeds.mean(), scene.human_states[:, 3].mean(), rtol=0.1)
    moving = [a for a in scene.agents if a.valid.sum() > 10 and a.states[a.valid, 3].mean() > 1.0]
    assert moving, "recorded traffic should be present"
    a = moving[0]
    v = a.valid
    step = np.linalg.norm(np.diff(a.states[v, :2], axis=0), axis=1) / 0.1
    assert np.all(step < 45.0)


def test_route_follows_the_logged_path(us101: list[Scene]) -> None:
    import shapely

    for scene in us101:
        route = shapely.LineString(scene.route_centerline)
        d = shapely.distance(route, shapely.points(scene.human_states[:, :2]))
        assert np.max(d) < 4.0, scene.scene_id  # within about a lane width of the route centreline
        assert scene.command in ("left", "straight", "right")


def test_lane_changes_and_adjacency(us101: list[Scene]) -> None:
    scene = us101[0]
    by_id = scene.lane_by_id
    assert any(lane.left_neighbor is not None or lane.right_neighbor is not None for lane in scene.lanes)
    for lane in scene.lanes:
        assert lane.width.shape == (len(lane.centerline),)
        assert np.all(lane.width > 0.5)
        for s in lane.successors:
            assert s in by_id


def test_intersection_connectors_and_lights(peach: list[Scene]) -> None:
    scene = peach[0]
    connectors = [lane for lane in scene.lanes if lane.is_connector]
    assert connectors and all(lane.intersection_id is not None for lane in connectors)
    assert any(a.kind == "intersection" for a in scene.drivable_areas)
    assert scene.traffic_lights
    by_id = scene.lane_by_id
    for light in scene.traffic_lights:
        assert by_id[light.lane_id].is_connector
        assert light.states.shape == (N_STATES,)
        assert set(np.unique(light.states)) <= {0, 1, 2, 3}
    assert {s.command for s in peach} >= {"left", "right"}


def test_dt_02_file_is_resampled_to_10hz() -> None:
    scenes = load_commonroad(A9)  # dt = 0.2 s, uncertain (interval) states of the 2018b format
    assert len(scenes) >= 5
    scene = scenes[0]
    assert scene.metadata["file_dt"] == pytest.approx(0.2)
    h = scene.human_states[:, 2]
    centre = scene.human_states[:, :2] + 1.461 * np.stack([np.cos(h), np.sin(h)], axis=1)  # Pacifica box centre
    # linear interpolation between 0.2 s samples: every other state is the midpoint of its neighbours
    second_diff = np.linalg.norm(centre[2:] - 2 * centre[1:-1] + centre[:-2], axis=1)
    assert min(second_diff[0::2].max(), second_diff[1::2].max()) < 1e-6
    assert 20.0 < scene.ego.speed < 35.0  # an autobahn


def test_min_past_and_stride_options() -> None:
    strict = load_commonroad(US101)
    relaxed = load_commonroad(US101, min_past=0.0)
    sparse = load_commonroad(US101, stride=2.0)
    assert len(relaxed) > len(strict) > len(sparse)
    assert min(s.metadata["history_s"] for s in relaxed) < 1.5
    capped = load_commonroad(US101, max_queries_per_file=3)
    assert len(capped) == 3


def test_file_without_usable_vehicle_names_file_and_reason() -> None:
    with pytest.raises(CommonRoadImportError, match=r"FRA_Anglet-1_1_T-1\.xml.*no usable vehicle.*3\.3 s"):
        load_commonroad(ANGLET)
    with pytest.raises(CommonRoadImportError, match=r"USA_Lanker-1_1_T-1\.xml.*1\.5 s of past"):
        load_commonroad(LANKER)


def test_malformed_file_is_named(tmp_path) -> None:
    bad = tmp_path / "broken.xml"
    bad.write_text("<commonRoad><lanelet id='1'><leftBound>")
    with pytest.raises(CommonRoadImportError, match=r"broken\.xml"):
        load_commonroad(bad)


def test_folder_skips_bad_files_with_a_warning(tmp_path) -> None:
    shutil.copy(US101, tmp_path)
    shutil.copy(ANGLET, tmp_path)
    (tmp_path / "broken.xml").write_text("not xml at all")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scenes = load_commonroad(tmp_path)
    skipped = [str(w.message) for w in caught if "skipping" in str(w.message)]
    assert len(skipped) == 2
    assert any("broken.xml" in m for m in skipped) and any("FRA_Anglet" in m for m in skipped)
    assert len(scenes) == len(load_commonroad(US101))


def test_bad_arguments() -> None:
    with pytest.raises(FileNotFoundError, match="paths_or_dir"):
        load_commonroad("/nonexistent/file.xml")
    with pytest.raises(ValueError, match="stride"):
        load_commonroad(US101, stride=0)
    with pytest.raises(ValueError, match="min_past"):
        load_commonroad(US101, min_past=-1)


def test_scenes_score_in_the_scorer(us101: list[Scene], peach: list[Scene]) -> None:
    scenes = us101[:8] + peach[:2]
    plans = np.stack([s.human_plan for s in scenes])[:, None]
    metrics = rtw_drive.score(scenes, plans)
    for key in rtw_drive.METRIC_KEYS:
        assert metrics[key].shape == (len(scenes), 1)
        assert np.all(np.isfinite(metrics[key]))
    # the logged human stays on the road in real maps (non-convex drivable areas, lane changes)
    assert metrics["dac"].mean() >= 0.9


def test_commonroad_env_is_registered_and_steps() -> None:
    import gymnasium as gym

    env = gym.make("rtw_drive/CommonRoad-v0", paths=US101)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    _, reward, terminated, _, info = env.step(info["human_plan"].astype(np.float32))
    assert terminated and set(rtw_drive.METRIC_KEYS) <= set(info["metrics"])
    assert 0.0 <= reward <= 1.0
