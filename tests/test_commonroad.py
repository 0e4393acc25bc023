"""CommonRoad import: on a real scenario shipped with the tests (tests/data/commonroad), on small scenarios written
here (seams between lanelets, broken time steps), and on the other real files of ../shared/data/commonroad where
present."""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad", reason="commonroad-io (extra [commonroad]) is not installed")

import rtw_drive
import shapely
from conftest import SHARED_DATA
from rtw_drive.scenes.commonroad import CommonRoadImportError, load_commonroad
from rtw_drive.scenes.commonroad.drivable import MAP_TOLERANCE, closing_stats, drivable_pieces, lanelet_polygon
from rtw_drive.scenes.commonroad.headings import motion_headings
from rtw_drive.scenes.commonroad.reader import _read
from rtw_drive.scenes.scene import N_PAST, N_STATES, Scene
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH

DATA = Path(__file__).parent / "data" / "commonroad"
A9 = DATA / "DEU_A9-3_1_T-1.xml"  # real, shipped: dt = 0.2 s, 2018b format (uncertain states), 32 lanelets

CR_DIR = os.path.join(SHARED_DATA, "commonroad")
US101 = os.path.join(CR_DIR, "USA_US101-4_1_T-1.xml")
PEACH = os.path.join(CR_DIR, "USA_Peach-4_8_T-1.xml")
ANGLET = os.path.join(CR_DIR, "FRA_Anglet-1_1_T-1.xml")
LANKER = os.path.join(CR_DIR, "USA_Lanker-1_1_T-1.xml")
shared = pytest.mark.skipif(not os.path.isdir(CR_DIR), reason=f"shared CommonRoad files not found at {CR_DIR}")


# ---------------------------------------------------------------------------------------------------- helpers
def pacifica_corners(poses: np.ndarray) -> np.ndarray:
    """(T, 4, 2) corners of the scorer's ego (docs/scoring.md section 1) at rear-axle poses (T, 3)."""
    x, y, h = (np.asarray(poses, dtype=np.float64)[:, k : k + 1] for k in range(3))
    lon = np.array([EGO_FRONT, EGO_FRONT, -EGO_REAR, -EGO_REAR])
    lat = np.array([1.0, -1.0, -1.0, 1.0]) * EGO_WIDTH / 2.0
    return np.stack([x + np.cos(h) * lon - np.sin(h) * lat, y + np.sin(h) * lon + np.cos(h) * lat], axis=-1)


def area_polygons(scene: Scene) -> list[shapely.Polygon]:
    return [shapely.Polygon(a.exterior, a.holes) for a in scene.drivable_areas]


def corners_inside(polygons: list, corners: np.ndarray) -> np.ndarray:
    """(P, T, 4): corner strictly inside polygon p, each polygon tested on its own (a boundary point is outside)."""
    return np.stack([shapely.contains_xy(p, corners[..., 0], corners[..., 1]) for p in polygons])


def off_road(polygons: list, corners: np.ndarray) -> np.ndarray:
    """(T,): NAVSIM's per-polygon corner rule: some corner is strictly inside no drivable polygon."""
    return ~corners_inside(polygons, corners).any(axis=0).all(axis=-1)


def in_one_polygon(polygons: list, corners: np.ndarray) -> np.ndarray:
    """(T,): all four corners strictly inside one and the same polygon."""
    return corners_inside(polygons, corners).all(axis=-1).any(axis=0)


def write_scenario(path: Path, lanelets: list[dict], cars: list[dict], dt: float = 0.1) -> Path:
    """A minimal CommonRoad 2020a file: lanelets (``id``, ``left``, ``right``, optional ``successors``,
    ``predecessors``, ``adj_left``, ``adj_right``) and cars (``id``, box-centre ``xy`` (T, 2), ``heading``,
    ``speed`` at every step from 0)."""

    def points(xy: np.ndarray) -> str:
        return "".join(f"<point><x>{x:.6f}</x><y>{y:.6f}</y></point>" for x, y in xy)

    def state(tag: str, x: float, y: float, h: float, v: float, step: int) -> str:
        return (
            f"<{tag}><position><point><x>{x:.6f}</x><y>{y:.6f}</y></point></position><orientation><exact>{h:.8f}"
            f"</exact></orientation><time><exact>{step}</exact></time><velocity><exact>{v:.6f}</exact></velocity>"
            f"<acceleration><exact>0.0</exact></acceleration></{tag}>"
        )

    body = []
    for ll in lanelets:
        refs = "".join(f'<predecessor ref="{p}"/>' for p in ll.get("predecessors", ()))
        refs += "".join(f'<successor ref="{s}"/>' for s in ll.get("successors", ()))
        for side in ("Left", "Right"):
            if ll.get(f"adj_{side.lower()}") is not None:
                refs += f'<adjacent{side} ref="{ll[f"adj_{side.lower()}"]}" drivingDir="same"/>'
        body.append(
            f'<lanelet id="{ll["id"]}"><leftBound>{points(ll["left"])}</leftBound><rightBound>{points(ll["right"])}'
            f"</rightBound>{refs}<laneletType>highway</laneletType></lanelet>"
        )
    for car in cars:
        rows = list(zip(*np.asarray(car["xy"]).T, car["heading"], car["speed"], strict=True))
        body.append(
            f'<dynamicObstacle id="{car["id"]}"><type>car</type><shape><rectangle><length>4.5</length><width>1.8'
            f"</width></rectangle></shape>{state('initialState', *rows[0], 0)}<trajectory>"
            + "".join(state("state", *r, k) for k, r in enumerate(rows) if k > 0)
            + "</trajectory></dynamicObstacle>"
        )
    path.write_text(
        f"<?xml version='1.0' encoding='UTF-8'?>\n<commonRoad timeStepSize=\"{dt}\" commonRoadVersion=\"2020a\" "
        'author="rtw_drive tests" affiliation="" source="" benchmarkID="ZAM_Seams-1_1_T-1" date="2024-01-01">'
        "<location><geoNameId>-999</geoNameId><gpsLatitude>999.0</gpsLatitude><gpsLongitude>999.0</gpsLongitude>"
        "</location><scenarioTags><interstate/></scenarioTags>" + "".join(body) + "</commonRoad>\n"
    )
    return path


# a rotation and offset so that no boundary is axis-aligned
_ROT, _SHIFT = 0.3, np.array([1000.0, -500.0])


def _world(xy: np.ndarray) -> np.ndarray:
    c, s = np.cos(_ROT), np.sin(_ROT)
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1) + _SHIFT


def _line(x: np.ndarray, y: float) -> np.ndarray:
    return _world(np.stack([x, np.full_like(x, y)], axis=-1))


def seam_scenario(tmp_path: Path, layout: str, seam: float) -> tuple[Path, list[dict], np.ndarray]:
    """Two 3.5 m lanelets side by side (``layout="side"``, the car changes lane across the seam) or end to end
    (``"end"``, the car drives across the join), ``seam`` apart (> 0 a gap, < 0 an overlap), boundaries sampled at
    different spacings. Returns the file, the lanelets and a dense sweep (rear-axle poses, 1 mm apart) of the
    Pacifica across the seam."""
    t = np.arange(81) * 0.1
    if layout == "side":
        xa, xb = np.arange(0, 151.0), np.linspace(0, 150, 116)
        lanelets = [
            {"id": 1, "left": _line(xa, 3.5), "right": _line(xa, 0.0), "adj_left": 2},
            {"id": 2, "left": _line(xb, 7.0 + seam), "right": _line(xb, 3.5 + seam), "adj_right": 1},
        ]
        x = 5.0 + 12.0 * t
        u = np.clip((t - 3.5) / 2.5, 0.0, 1.0)
        y = 1.75 + (3.5 + seam) * 0.5 * (1.0 - np.cos(np.pi * u))
        sweep_y = np.arange(1.2, 5.8 + seam, 0.001)
        sweep = np.stack([np.full_like(sweep_y, 60.0), sweep_y, np.zeros_like(sweep_y)], axis=-1)
    else:
        xa, xb = np.arange(0, 76.0), np.linspace(75 + seam, 150, 58)
        lanelets = [
            {"id": 1, "left": _line(xa, 3.5), "right": _line(xa, 0.0), "successors": [2]},
            {"id": 2, "left": _line(xb, 3.5), "right": _line(xb, 0.0), "predecessors": [1]},
        ]
        x = 5.0 + 12.0 * t
        y = np.full_like(t, 1.75)
        sweep_x = np.arange(68.0, 78.0, 0.001)
        sweep = np.stack([sweep_x, np.full_like(sweep_x, 1.75), np.zeros_like(sweep_x)], axis=-1)
    xy = _world(np.stack([x, y], axis=-1))
    heading = np.unwrap(np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0])))
    speed = np.linalg.norm(np.gradient(xy, 0.1, axis=0), axis=1)
    car = {"id": 100, "xy": xy, "heading": heading, "speed": speed}
    sweep_world = np.column_stack([_world(sweep[:, :2]), sweep[:, 2] + _ROT])
    return write_scenario(tmp_path / f"seam_{layout}.xml", lanelets, [car]), lanelets, sweep_world


# ---------------------------------------------------------------------------------------------------- seams
@pytest.mark.parametrize("layout", ["side", "end"])
@pytest.mark.parametrize("seam", [0.01, -0.01], ids=["gap_1cm", "overlap_1cm"])
def test_car_across_a_seam_is_never_off_road(tmp_path: Path, layout: str, seam: float) -> None:
    path, lanelets, sweep = seam_scenario(tmp_path, layout, seam)
    scenes = load_commonroad(path)
    assert len(scenes) == 3
    raw = [lanelet_polygon(ll["left"], ll["right"]) for ll in lanelets]
    corners = pacifica_corners(sweep)
    if seam > 0:  # the seam is real: with the lanelets as given, the swept car is off road somewhere
        assert off_road(raw, corners).any()
    for scene in scenes:
        polys = area_polygons(scene)
        assert len(polys) == 1  # one connected road piece
        # the dense sweep and the recorded driver: every corner inside, all four in one polygon, at every pose
        for poses in (sweep, scene.human_states[:, :3]):
            c = pacifica_corners(poses)
            assert not off_road(polys, c).any()
            assert in_one_polygon(polys, c).all()
        # lane polygons (what the scorer's lane rules read) tile the road: the box centre is always in one
        lanes = [shapely.Polygon(np.vstack([ln.left_boundary, ln.right_boundary[::-1]])) for ln in scene.lanes]
        centre = corners.mean(axis=1)
        assert np.stack([shapely.intersects_xy(p, centre[:, 0], centre[:, 1]) for p in lanes]).any(axis=0).all()
        # the road is not widened: 1 cm outside its outer edges is off road, 1 cm inside is on it
        width = 7.0 + seam if layout == "side" else 3.5
        for v, inside in ((-0.01, False), (0.01, True), (width - 0.01, True), (width + 0.01, False)):
            p = _world(np.array([[40.0, v], [110.0, v]]))
            assert np.all(np.any([shapely.contains_xy(q, p[:, 0], p[:, 1]) for q in polys], axis=0) == inside), v
        # the area grows by the gap it closes and no more
        gap_area = max(seam, 0.0) * (150.0 if layout == "side" else 3.5)
        assert shapely.union_all(raw).area - 1e-4 <= polys[0].area <= shapely.union_all(raw).area + gap_area + 1e-3


def test_seam_wider_than_the_tolerance_stays_open(tmp_path: Path) -> None:
    path, _, sweep = seam_scenario(tmp_path, "side", 0.2)
    scene = load_commonroad(path, max_queries_per_file=1)[0]
    polys = area_polygons(scene)
    assert len(polys) == 2  # 20 cm apart: two separate roads, not merged
    assert off_road(polys, pacifica_corners(sweep)).any()
    with pytest.raises(ValueError, match="map_tolerance"):
        load_commonroad(path, map_tolerance=-0.01)
    with pytest.raises(ValueError, match="map_tolerance"):
        load_commonroad(path, map_tolerance=1.0)
    # the tolerance is the user's: 0 keeps the lanelets as given, the gap closes at 25 cm
    assert len(load_commonroad(path, map_tolerance=0.25, max_queries_per_file=1)[0].drivable_areas) == 1


def test_map_closing_on_a_real_map() -> None:
    lanelets = _read(A9).lanelet_network.lanelets
    raw = [lanelet_polygon(ll.left_vertices, ll.right_vertices) for ll in lanelets]
    scene = load_commonroad(A9, max_queries_per_file=1, crop_radius=1e4)[0]
    pieces = area_polygons(scene)
    stats = closing_stats(raw, pieces)
    assert stats["parts"] == stats["raw_parts"] == 1
    assert stats["removed_area"] < 1e-3 and stats["max_removed_width"] <= MAP_TOLERANCE  # every lanelet is covered
    assert stats["added_area"] < 1e-4 * stats["raw_area"]  # about 0.7 m^2 of seams on 40,000 m^2
    assert stats["max_added_width"] <= 2 * MAP_TOLERANCE + 1e-3  # nothing wider than the seams is added
    assert drivable_pieces([], MAP_TOLERANCE) == []


# ---------------------------------------------------------------------------------------------------- real data (shipped)
@pytest.fixture(scope="module")
def a9() -> list[Scene]:
    return load_commonroad(A9)


def test_queries_are_valid_scenes(a9: list[Scene]) -> None:
    assert len(a9) == 7
    for scene in a9:
        scene.validate()
        assert scene.human_states.shape == (N_STATES, 4)
        assert scene.ego.past_poses.shape == (N_PAST, 3)
        assert scene.metadata["history_s"] == pytest.approx(1.5)
        assert scene.metadata["time_step_ratio"] == pytest.approx(1.0, abs=0.05)
        assert scene.human_plan[0, 0] > 0.0 and np.all(np.diff(scene.human_plan[:, 0]) > 0.0)  # an autobahn
        assert np.all(np.isfinite(scene.route_centerline))
        assert abs(scene.ego.acceleration) < 3.0  # fitted over +-0.5 s, not a one-step difference of noisy speeds
    ids = [s.scene_id for s in a9]
    assert len(set(ids)) == len(ids)


def test_json_round_trip(a9: list[Scene]) -> None:
    scene = a9[0]
    again = Scene.from_json(json.dumps(scene.to_dict()))
    assert again.to_dict() == scene.to_dict()


def test_ego_follows_its_logged_track_and_others_replay(a9: list[Scene]) -> None:
    scene = a9[0]
    speeds = np.linalg.norm(np.diff(scene.human_states[:, :2], axis=0), axis=1) / 0.1
    np.testing.assert_allclose(speeds.mean(), scene.human_states[:, 3].mean(), rtol=0.05)
    moving = [a for a in scene.agents if a.valid.sum() > 10 and a.states[a.valid, 3].mean() > 1.0]
    assert moving, "recorded traffic should be present"
    for a in moving:
        step = np.linalg.norm(np.diff(a.states[a.valid, :2], axis=0), axis=1) / 0.1
        assert np.all(step < 60.0)


def test_route_follows_the_logged_path_and_lanes_are_linked(a9: list[Scene]) -> None:
    for scene in a9:
        route = shapely.LineString(scene.route_centerline)
        d = shapely.distance(route, shapely.points(scene.human_states[:, :2]))
        assert np.max(d) < 4.0, scene.scene_id  # within about a lane width of the route centreline
        assert scene.command in ("left", "straight", "right")
        by_id = scene.lane_by_id
        assert any(lane.left_neighbor is not None or lane.right_neighbor is not None for lane in scene.lanes)
        for lane in scene.lanes:
            assert lane.width.shape == (len(lane.centerline),)
            assert np.all(lane.width > 0.5)
            assert all(s in by_id for s in lane.successors)


def test_dt_02_file_is_resampled_to_10hz(a9: list[Scene]) -> None:
    scene = a9[0]
    assert scene.metadata["file_dt"] == pytest.approx(0.2)
    h = scene.human_states[:, 2]
    centre = scene.human_states[:, :2] + 1.461 * np.stack([np.cos(h), np.sin(h)], axis=1)  # Pacifica box centre
    # linear interpolation between 0.2 s samples: every other state is the midpoint of its neighbours
    second_diff = np.linalg.norm(centre[2:] - 2 * centre[1:-1] + centre[:-2], axis=1)
    assert min(second_diff[0::2].max(), second_diff[1::2].max()) < 1e-6
    assert 20.0 < scene.ego.speed < 35.0


def test_min_past_and_stride_options(a9: list[Scene]) -> None:
    relaxed = load_commonroad(A9, min_past=0.0)
    sparse = load_commonroad(A9, min_past=0.0, stride=2.0)
    assert len(relaxed) > len(sparse) > len(a9)
    assert min(s.metadata["history_s"] for s in relaxed) < 1.5
    assert len(load_commonroad(A9, max_queries_per_file=3)) == 3


def test_recorded_drivers_on_the_real_map_are_on_the_road(a9: list[Scene]) -> None:
    for scene in a9:
        polys = area_polygons(scene)
        corners = pacifica_corners(scene.human_states[:, :3])
        assert not off_road(polys, corners).any(), scene.scene_id
        assert in_one_polygon(polys, corners).all(), scene.scene_id


def test_scenes_score_in_the_scorer(a9: list[Scene]) -> None:
    plans = np.stack([s.human_plan for s in a9])[:, None]
    metrics = rtw_drive.score(a9, plans)
    for key in rtw_drive.METRIC_KEYS:
        assert metrics[key].shape == (len(a9), 1)
        assert np.all(np.isfinite(metrics[key]))
    assert metrics["nc"].min() == 1.0


def test_commonroad_env_is_registered_and_steps() -> None:
    import gymnasium as gym

    env = gym.make("rtw_drive/CommonRoad-v0", paths=str(A9))
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    _, reward, terminated, _, info = env.step(info["human_plan"].astype(np.float32))
    assert terminated and set(rtw_drive.METRIC_KEYS) <= set(info["metrics"])
    assert 0.0 <= reward <= 1.0


# ---------------------------------------------------------------------------------------------------- broken time steps
def _with_time_step(tmp_path: Path, factor: float) -> Path:
    """The shipped file with its declared ``timeStepSize`` multiplied by ``factor`` (the recording unchanged)."""
    text = A9.read_text()
    assert 'timeStepSize="0.2"' in text
    out = tmp_path / f"DEU_A9-3_1_T-1_dt_x{factor:g}.xml"
    out.write_text(text.replace('timeStepSize="0.2"', f'timeStepSize="{0.2 * factor:g}"', 1))
    return out


def _ratio(message: str) -> float:
    return float(re.search(r"speed\) over \d+ moving vehicles is (\d+\.\d+)", message).group(1))


@pytest.mark.parametrize(("factor", "ratio"), [(0.5, 2.0), (0.2, 5.0), (2.0, 0.5)])
def test_broken_time_step_is_refused(tmp_path: Path, factor: float, ratio: float) -> None:
    """Positions advancing 2x or 5x farther per step than speed * dt (declared step too short), or half as far."""
    path = _with_time_step(tmp_path, factor)
    named = rf"DEU_A9-3_1_T-1_dt_x{factor:g}\.xml.*timeStepSize={0.2 * factor:g} s"
    with pytest.raises(CommonRoadImportError, match=named) as err:
        load_commonroad(path)
    assert _ratio(str(err.value)) == pytest.approx(ratio, rel=0.02)


def test_broken_time_step_check_options(tmp_path: Path) -> None:
    slow = _with_time_step(tmp_path, 2.0)  # tracks last 12 s: it still yields queries
    with pytest.warns(UserWarning, match=r"timeStepSize=0\.4 s") as record:
        scenes = load_commonroad(slow, check_time_step="warn")
    assert _ratio(str(record[0].message)) == pytest.approx(0.5, rel=0.02)
    assert scenes and scenes[0].metadata["time_step_ratio"] == pytest.approx(0.5, abs=0.02)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        scenes = load_commonroad(slow, check_time_step="ignore")
    assert scenes[0].metadata["time_step_ratio"] is None
    fast = _with_time_step(tmp_path, 0.2)  # 5x: tracks shrink to 1.2 s, so no query survives once the check passes
    with pytest.warns(UserWarning, match="timeStepSize=0.04 s"):
        with pytest.raises(CommonRoadImportError, match="no usable vehicle"):
            load_commonroad(fast, check_time_step="warn")
    with pytest.raises(ValueError, match=r"check_time_step must be one of \['raise', 'warn', 'ignore'\]"):
        load_commonroad(A9, check_time_step="maybe")
    # in a folder, each broken file is skipped with a warning naming it, the others load
    shutil.copy(A9, tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        folder = load_commonroad(tmp_path)
    skipped = sorted(str(w.message) for w in caught if "skipping" in str(w.message))
    assert len(skipped) == 2 and "dt_x0.2.xml" in skipped[0] and "dt_x2.xml" in skipped[1]
    assert all("time step" in m for m in skipped)
    assert len(folder) == 7


# ---------------------------------------------------------------------------------------------------- recorded headings
def _smootherstep(u: np.ndarray) -> np.ndarray:
    """0 -> 1 with continuous velocity and acceleration (a lane change's lateral profile)."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u)


def heading_scenario(tmp_path: Path, bias_deg: float, noise_deg: float = 0.0) -> tuple[Path, dict[int, np.ndarray]]:
    """Three 3.75 m lanes 800 m long (rotated off the axes); car 100 (the ego) drives at 27 m/s and changes lane to
    the left between 5 and 9 s, car 101 follows its lane 30 m ahead at 25 m/s. Positions are exact; every recorded
    heading is the true direction of travel plus ``bias_deg`` (plus zero-mean noise of ``noise_deg``). Returns the
    file and each car's true direction of travel (rad) at 10 Hz from 0 s."""
    x = np.arange(0.0, 801.0, 10.0)
    lanelets = [
        {"id": k + 1, "left": _line(x, 3.75 * (k + 1)), "right": _line(x, 3.75 * k),
         **({"adj_left": k + 2} if k < 2 else {}), **({"adj_right": k} if k > 0 else {})}
        for k in range(3)
    ]  # fmt: skip
    t = np.arange(151) * 0.1
    rng = np.random.default_rng(0)
    cars, truth = [], {}
    for oid, (x0, v, y0, dy) in {100: (10.0, 27.0, 5.625, 3.75), 101: (40.0, 25.0, 1.875, 0.0)}.items():
        u = (t - 5.0) / 4.0
        local = np.stack([x0 + v * t, y0 + dy * _smootherstep(u)], axis=-1)
        slope = dy * np.where((u > 0) & (u < 1), 30.0 * u**2 * (1.0 - u) ** 2, 0.0) / 4.0  # dy/dt
        direction = np.arctan2(slope, np.full_like(t, v)) + _ROT
        truth[oid] = direction
        recorded = direction + np.radians(bias_deg) + np.radians(noise_deg) * rng.standard_normal(len(t))
        cars.append({"id": oid, "xy": _world(local), "heading": recorded, "speed": np.hypot(slope, v)})
    return write_scenario(tmp_path / f"heading_bias_{bias_deg:g}.xml", lanelets, cars), truth


def box_centre(scene: Scene) -> np.ndarray:
    """(41, 2) the recorded box centre of the ego: 1.461 m ahead of the human rear-axle poses along their heading."""
    h = scene.human_states[:, 2]
    return scene.human_states[:, :2] + (EGO_FRONT - EGO_REAR) / 2.0 * np.stack([np.cos(h), np.sin(h)], axis=1)


def _heading_error_deg(scene: Scene, truth: np.ndarray) -> np.ndarray:
    """Degrees: the ego's human headings (rear axle poses share the box's heading) minus the true direction."""
    k = round(scene.metadata["t0"] / 0.1) + np.arange(N_STATES)
    return np.degrees(np.angle(np.exp(1j * (scene.human_states[:, 2] - truth[k]))))


def test_heading_bias_is_corrected_by_motion_and_auto(tmp_path: Path) -> None:
    path, truth = heading_scenario(tmp_path, bias_deg=1.0)
    loaded = {mode: load_commonroad(path, heading=mode) for mode in ("recorded", "motion", "auto")}
    assert [len(v) for v in loaded.values()] == [20, 20, 20]  # both cars, 10 queries each
    for mode, scenes in loaded.items():
        for scene in scenes:
            assert scene.metadata["heading_bias_deg"] == pytest.approx(1.0, abs=0.01)  # measured the same in every mode
            assert scene.metadata["heading_error_p95_deg"] == pytest.approx(1.0, abs=0.06)  # lane change: smoothing
            ego = scene.metadata["ego_obstacle_id"]
            err = _heading_error_deg(scene, truth[ego])
            agent = next(a for a in scene.agents if a.id in truth)
            k = round(scene.metadata["t0"] / 0.1) + np.arange(N_STATES)
            agent_err = np.degrees(np.angle(np.exp(1j * (agent.states[:, 2] - truth[agent.id][k]))))[agent.valid]
            if mode == "recorded":  # left alone: the file's headings, 1 degree off
                assert scene.metadata["heading_source"] == "recorded"
                np.testing.assert_allclose(err, 1.0, atol=1e-6)
                np.testing.assert_allclose(agent_err, 1.0, atol=1e-6)
            else:  # ego and agents: the direction of travel (smoothed over 1 s: within 0.15 degrees in the lane change)
                assert scene.metadata["heading_source"] == "motion"
                assert np.abs(err).max() < 0.15, (mode, scene.scene_id)
                assert np.abs(agent_err).max() < 0.15
    # positions and speeds are the recording's in every mode; the rear axle sits behind the box centre along the heading
    rec, mot = loaded["recorded"][0], loaded["auto"][0]
    np.testing.assert_allclose(box_centre(rec), box_centre(mot), atol=1e-6)
    np.testing.assert_allclose(rec.human_states[:, 3], mot.human_states[:, 3])
    assert loaded["auto"][0].to_dict() == loaded["motion"][0].to_dict()


@pytest.mark.parametrize(("bias_deg", "source"), [(0.0, "recorded"), (0.15, "recorded"), (0.5, "motion"), (-1.0, "motion")])
def test_auto_decides_from_the_measured_bias(tmp_path: Path, bias_deg: float, source: str) -> None:
    """Headings off by up to the 0.25 degree threshold (noise of 0.5 degree on top) are kept, larger biases either way
    are corrected; under "auto" a file it keeps loads exactly as under "recorded"."""
    path, _ = heading_scenario(tmp_path, bias_deg=bias_deg, noise_deg=0.5)
    auto = load_commonroad(path, heading="auto")
    assert {s.metadata["heading_source"] for s in auto} == {source}
    assert auto[0].metadata["heading_bias_deg"] == pytest.approx(bias_deg, abs=0.1)
    if source == "recorded":
        assert [s.to_dict() for s in auto] == [s.to_dict() for s in load_commonroad(path, heading="recorded")]


def test_motion_headings_keep_the_recorded_heading_when_slow() -> None:
    """Standing: the recorded heading; moving: the direction of travel; continuous in between; backwards: still facing
    the way the car faces; irregular time steps: the same."""
    t = np.arange(0.0, 12.0, 0.1)
    v = np.clip(t - 4.0, 0.0, 6.0)  # stands 4 s, accelerates at 1 m/s^2 to 6 m/s
    s = np.cumsum(v) * 0.1
    direction = 0.4
    recorded = direction + np.radians(5.0)
    states = np.column_stack([s * np.cos(direction), s * np.sin(direction), np.full_like(t, recorded), v])
    h = motion_headings(t, states)
    assert np.all(h[t < 4.5] == recorded)  # standing or slower than 1 m/s
    np.testing.assert_allclose(h[t > 7.5], direction, atol=1e-9)  # faster than 3 m/s
    assert np.all(np.diff(h) <= 1e-12) and np.abs(np.diff(h)).max() < np.radians(5.0) / 5  # monotone, no jump
    backwards = states.copy()
    backwards[:, :2] *= -1.0  # the same car moving in reverse: it keeps facing the same way
    np.testing.assert_allclose(motion_headings(t, backwards)[t > 7.5], direction, atol=1e-9)
    keep = np.ones(len(t), dtype=bool)
    keep[[50, 51, 80, 95]] = False  # missing samples
    np.testing.assert_allclose(motion_headings(t[keep], states[keep])[t[keep] > 7.5], direction, atol=1e-9)
    one = states[:1]
    assert motion_headings(t[:1], one) == pytest.approx(recorded)


def test_a9_headings_come_from_the_motion(a9: list[Scene]) -> None:
    """The shipped A9 file's recorded headings are 0.6 to 0.9 degrees off every car's direction of travel, all the
    same way: "auto" (the default) takes the motion, so that the tracked human stays on its recorded path."""
    recorded = load_commonroad(A9, heading="recorded")
    for scene, rec in zip(a9, recorded, strict=True):
        assert scene.metadata["heading_source"] == "motion" and rec.metadata["heading_source"] == "recorded"
        assert 0.6 < scene.metadata["heading_bias_deg"] == rec.metadata["heading_bias_deg"] < 0.9
        off = []  # median over the query of heading minus the direction of the box centre's displacement
        for s in (scene, rec):
            move = np.diff(box_centre(s), axis=0)
            mid = 0.5 * (s.human_states[1:, 2] + s.human_states[:-1, 2])
            off.append(np.median(np.degrees(np.angle(np.exp(1j * (mid - np.arctan2(move[:, 1], move[:, 0])))))))
        assert abs(off[0]) < 0.1 and off[1] > 0.4, scene.scene_id
    metrics = rtw_drive.score(a9, np.stack([s.human_plan for s in a9])[:, None])
    assert metrics["dac"].min() == 1.0 and metrics["nc"].min() == 1.0


def test_heading_option_is_validated() -> None:
    for bad in ("Motion", "yes", None, 1):
        with pytest.raises(ValueError, match=r"heading must be one of \['recorded', 'motion', 'auto'\]"):
            load_commonroad(A9, heading=bad)


# ---------------------------------------------------------------------------------------------------- bad input
def test_malformed_file_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "broken.xml"
    bad.write_text("<commonRoad><lanelet id='1'><leftBound>")
    with pytest.raises(CommonRoadImportError, match=r"broken\.xml"):
        load_commonroad(bad)


def _short_track_file(tmp_path: Path) -> Path:
    x = np.arange(0, 101.0)
    lanelets = [{"id": 1, "left": np.stack([x, np.full_like(x, 3.5)], 1), "right": np.stack([x, np.zeros_like(x)], 1)}]
    t = np.arange(33) * 0.1  # 3.2 s: shorter than 1.5 s of past + 4 s of future
    car = {"id": 7, "xy": np.stack([5 + 10 * t, np.full_like(t, 1.75)], 1), "heading": 0 * t, "speed": 0 * t + 10}
    return write_scenario(tmp_path / "short.xml", lanelets, [car])


def test_file_without_usable_vehicle_names_file_and_reason(tmp_path: Path) -> None:
    with pytest.raises(CommonRoadImportError, match=r"short\.xml.*no usable vehicle.*1\.5 s of past.*3\.2 s"):
        load_commonroad(_short_track_file(tmp_path))


def test_folder_skips_bad_files_with_a_warning(tmp_path: Path) -> None:
    shutil.copy(A9, tmp_path)
    _short_track_file(tmp_path)
    (tmp_path / "broken.xml").write_text("not xml at all")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scenes = load_commonroad(tmp_path)
    skipped = [str(w.message) for w in caught if "skipping" in str(w.message)]
    assert len(skipped) == 2
    assert any("broken.xml" in m for m in skipped) and any("short.xml" in m for m in skipped)
    assert len(scenes) == 7


def test_bad_arguments() -> None:
    with pytest.raises(FileNotFoundError, match="paths_or_dir"):
        load_commonroad("/nonexistent/file.xml")
    with pytest.raises(ValueError, match="stride"):
        load_commonroad(A9, stride=0)
    with pytest.raises(ValueError, match="min_past"):
        load_commonroad(A9, min_past=-1)


# ---------------------------------------------------------------------------------------------------- shared files
@pytest.fixture(scope="module")
def us101() -> list[Scene]:
    return load_commonroad(US101)


@shared
def test_us101_queries_lane_changes_and_scores(us101: list[Scene]) -> None:
    assert len(us101) >= 30
    for scene in us101:
        scene.validate()
        assert scene.human_plan[0, 0] > -0.1  # queued NGSIM cars jitter by centimetres
        assert np.all(np.diff(scene.human_plan[:, 0]) > -0.1)
    assert any(len(set(s.route_lane_ids)) > 1 for s in us101)
    metrics = rtw_drive.score(us101, np.stack([s.human_plan for s in us101])[:, None])
    assert all(np.all(np.isfinite(metrics[k])) for k in rtw_drive.METRIC_KEYS)


@shared
def test_intersection_connectors_and_lights() -> None:
    peach = load_commonroad(PEACH)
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


@shared
def test_shared_files_without_usable_vehicle() -> None:
    with pytest.raises(CommonRoadImportError, match=r"FRA_Anglet-1_1_T-1\.xml.*no usable vehicle.*3\.3 s"):
        load_commonroad(ANGLET)
    with pytest.raises(CommonRoadImportError, match=r"USA_Lanker-1_1_T-1\.xml.*1\.5 s of past"):
        load_commonroad(LANKER)


@shared
@pytest.mark.parametrize("name", ["USA_US101-4_1_T-1", "USA_Peach-4_8_T-1", "USA_Lanker-1_1_T-1"])
def test_shared_maps_have_no_seams(name: str) -> None:
    """On the NGSIM maps (hairline holes between lanelets: 40 on US-101), the drivable pieces cover every lanelet,
    close every seam narrower than the tolerance, add nothing wider, and leave no drivable polygon touching another
    along a seam: a corner on the road is strictly inside a polygon."""
    path = os.path.join(CR_DIR, f"{name}.xml")
    raw = [lanelet_polygon(ll.left_vertices, ll.right_vertices) for ll in _read(path).lanelet_network.lanelets]
    scenes = load_commonroad(path, min_past=0.0, crop_radius=1e4, max_queries_per_file=1)
    pieces = [p for p, a in zip(area_polygons(scenes[0]), scenes[0].drivable_areas, strict=True) if a.kind == "road"]
    stats = closing_stats(raw, pieces)
    assert stats["max_added_width"] <= 2 * MAP_TOLERANCE + 1e-3 and stats["max_removed_width"] <= MAP_TOLERANCE
    assert stats["added_area"] < 1e-3 * stats["raw_area"] and stats["removed_area"] < 1e-4 * stats["raw_area"]
    assert all(shapely.maximum_inscribed_circle(shapely.Polygon(h), 1e-3).length > MAP_TOLERANCE
               for p in pieces for h in p.interiors)  # fmt: skip
    assert stats["parts"] == 1


@shared
@pytest.mark.parametrize("name", ["USA_US101-4_1_T-1", "USA_Peach-4_8_T-1", "USA_Lanker-1_1_T-1"])
def test_auto_keeps_crab_free_recordings(name: str) -> None:
    """The NGSIM recordings' headings agree with their positions' direction of travel (median bias 0.002 degrees or
    less): "auto" loads them exactly as "recorded"."""
    path = os.path.join(CR_DIR, f"{name}.xml")
    auto = load_commonroad(path, min_past=0.0, heading="auto")
    recorded = load_commonroad(path, min_past=0.0, heading="recorded")
    assert {s.metadata["heading_source"] for s in auto} == {"recorded"}
    assert abs(auto[0].metadata["heading_bias_deg"]) < 0.01
    assert [s.to_dict() for s in auto] == [s.to_dict() for s in recorded]
