"""Reading NAVSIM metric caches (rtw_drive.scenes.navsim): path forms, versions, the restricted unpickler, bad
input, the on-disk scene store. The fixture caches are tests/data/navsim (see tests/data/README.md)."""

from __future__ import annotations

import gzip
import json
import lzma
import os
import pickle
import pickletools
import shutil
from pathlib import Path

import numpy as np
import pytest
import rtw_drive
from rtw_drive.scenes import navsim
from rtw_drive.scenes.navsim import MetricCacheError, UnsafePickleError, load_metric_cache, load_metric_caches
from rtw_drive.scenes.navsim import loader as navsim_loader
from rtw_drive.scenes.navsim.unpickler import loads

DATA = Path(__file__).parent / "data" / "navsim"
EXPECTED = json.load(gzip.open(DATA / "expected.json.gz", "rt"))
REC = EXPECTED["caches"][0]  # a generated scene
REC_CR = EXPECTED["caches"][-1]  # a CommonRoad scene


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    """A scene store shared by this module's tests (the first load of a pickle fills it, later ones read it)."""
    return tmp_path_factory.mktemp("navsim_store")


@pytest.fixture(scope="module")
def v2_scenes(store) -> list:
    return load_metric_caches(DATA / "v2", cache_dir=store)


def _pickle(version: str, rec: dict = REC) -> Path:
    return DATA / rec["files"][version]


def _raw(version: str, rec: dict = REC) -> bytes:
    return lzma.decompress(_pickle(version, rec).read_bytes())


def _write(tmp_path: Path, data: bytes, name: str = "0123456789abcdef", compress: bool = True) -> Path:
    p = tmp_path / "log" / "unknown" / name / "metric_cache.pkl"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(lzma.compress(data, preset=0) if compress else data)
    return p


# --------------------------------------------------------------------------------------------- reading
@pytest.mark.parametrize("version", ["v1_1", "v2"])
def test_one_pickle_scene_and_metadata(version):
    scene = load_metric_cache(_pickle(version), cache_dir=False)
    assert isinstance(scene, rtw_drive.Scene)
    assert scene.scene_id == REC["token"]
    meta = scene.metadata
    assert meta["token"] == REC["token"] and meta["log_name"] == REC["log_name"]
    assert meta["version"] == version and meta["timepoint_us"] == REC["timepoint_us"]
    assert meta["human_source"] == ("human_trajectory" if version == "v2" else "pdm_closed")
    assert meta["frames_after_4s_with_objects"] == 0  # the fixture's v1.1 frames past 4 s are empty; v2 has 41
    assert scene.ep_reference is not None and scene.ep_reference.shape == (41, 3)
    # the stored PDM-Closed trajectory starts at the ego's rear axle
    np.testing.assert_allclose(scene.ep_reference[0], scene.ego.pose, atol=1e-9)
    assert scene.lanes and scene.drivable_areas and len(scene.route_centerline) >= 2
    assert set(scene.route_lane_ids) <= {lane.id for lane in scene.lanes}
    if version == "v2":  # the human trajectory as the scene's human plan
        plan = next(p for p in REC["plans"] if p["name"] == "human")
        np.testing.assert_allclose(scene.human_plan, plan["poses"], atol=1e-9)
        assert scene.ego.past_speeds is not None and scene.ego.past_speeds[-1] == scene.ego.speed


def test_path_forms_give_the_same_scenes(tmp_path, store, v2_scenes):
    csv_path = DATA / EXPECTED["metadata_csv"]["v2"]
    by_csv = load_metric_caches(csv_path, cache_dir=store)
    by_root = v2_scenes
    assert len(by_csv) == len(by_root) == len(EXPECTED["caches"])
    assert {s.scene_id for s in by_csv} == {r["token"] for r in EXPECTED["caches"]}
    assert sorted(s.scene_id for s in by_root) == sorted(s.scene_id for s in by_csv)
    paths = [_pickle("v2", r) for r in EXPECTED["caches"][:3]]
    by_list = load_metric_caches(paths, cache_dir=store)
    assert [s.scene_id for s in by_list] == [r["token"] for r in EXPECTED["caches"][:3]]
    # a CSV of another machine's absolute paths resolves below the CSV's cache root
    root = tmp_path / "cache"
    shutil.copytree(DATA / "v2", root)
    moved_paths = [r["files"]["v2"].split("/", 1)[1] for r in EXPECTED["caches"][:2]]
    lines = ["file_name"] + [f"/elsewhere/exp/metric_cache/{p}" for p in moved_paths]
    (root / "metadata" / "moved.csv").write_text("\n".join(lines) + "\n")
    moved = load_metric_caches(root / "metadata" / "moved.csv", cache_dir=store)
    assert [s.scene_id for s in moved] == [r["token"] for r in EXPECTED["caches"][:2]]


def test_object_types_and_lights(v2_scenes):
    scenes = v2_scenes
    kinds = {(a.kind, a.subtype) for s in scenes for a in s.agents}
    assert ("vehicle", None) in kinds and any(k == "static" for k, _ in kinds)
    assert any(s.traffic_lights for s in scenes), "the fixture has red on-route connectors"
    for s in scenes:
        for light in s.traffic_lights:
            assert s.lane_by_id[light.lane_id].is_connector
            assert (light.states == rtw_drive.scenes.scene.LIGHT_RED).any()


@pytest.mark.parametrize("version", ["v1_1", "v2"])
def test_version_detection_and_override(version):
    cache = loads(_raw(version))
    assert navsim.detect_version(cache) == version
    assert load_metric_cache(_pickle("v2"), version="v1_1", cache_dir=False).metadata["version"] == "v1_1"
    with pytest.raises(MetricCacheError, match=r"metric_cache\.pkl: missing field MetricCache\.(current_tracked|past_human)"):
        load_metric_cache(_pickle("v1_1"), version="v2", cache_dir=False)
    with pytest.raises(ValueError, match=r"version must be one of \['auto', 'v1_1', 'v2'\], got 'v3'"):
        load_metric_caches(_pickle(version), version="v3")


def test_scene_round_trip_keeps_the_new_fields():
    scene = load_metric_cache(_pickle("v2"), cache_dir=False)
    back = rtw_drive.Scene.from_json(scene.to_json())
    np.testing.assert_array_equal(back.ep_reference, scene.ep_reference)
    np.testing.assert_array_equal(back.ego.past_speeds, scene.ego.past_speeds)
    np.testing.assert_array_equal(back.ego.past_accelerations, scene.ego.past_accelerations)
    plans = np.array([p["poses"] for p in REC["plans"]])
    a, b = rtw_drive.score(scene, plans), rtw_drive.score(back, plans)
    for k in ("pdms", "epdms", "ep", "hc"):
        np.testing.assert_allclose(a[k], b[k], atol=1e-12)
    # old scenes (no new fields) serialise as before
    old = rtw_drive.make_scenes("train", [0])[0]
    d = old.to_dict()
    assert "ep_reference" not in d and "past_speeds" not in d["ego"]
    assert rtw_drive.Scene.from_dict(d).ep_reference is None


# --------------------------------------------------------------------------------------------- safety
class _RunsACommand:
    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return os.system, (f"touch {self.target}",)


def test_crafted_pickle_is_refused_and_nothing_runs(tmp_path):
    target = tmp_path / "pwned"
    data = pickle.dumps({"observation": _RunsACommand(str(target))}, protocol=pickle.HIGHEST_PROTOCOL)
    with pytest.raises(UnsafePickleError, match=rf"global {os.system.__module__}\.system is not allowed"):
        loads(data)
    path = _write(tmp_path, data)
    with pytest.raises(MetricCacheError, match=rf"{path}: global {os.system.__module__}\.system is not allowed"):
        load_metric_cache(path, cache_dir=False)
    assert not target.exists()
    # the same pickle does run the command with plain pickle.load: the test's payload is real
    pickle.loads(data)
    assert target.exists()


def test_other_globals_are_refused():
    for module, name in [("builtins", "eval"), ("subprocess", "Popen"), ("numpy", "load"), ("nuplan.x", "Agent")]:
        data = b"\x80\x04\x8c" + bytes([len(module)]) + module.encode()
        data += b"\x8c" + bytes([len(name)]) + name.encode() + b"\x93."
        with pytest.raises(UnsafePickleError, match=rf"global {module}\.{name} is not allowed"):
            loads(data)


def _rename_strings(data: bytes, old: str, new: str) -> bytes:
    """Re-encode a pickle with ``old`` replaced by ``new`` in every string opcode (frames dropped: optional)."""
    out = bytearray()
    ops = list(pickletools.genops(data))
    for i, (op, value, pos) in enumerate(ops):
        end = ops[i + 1][2] if i + 1 < len(ops) else len(data)
        if op.name == "FRAME":
            continue
        if op.name in ("SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8") and old in value:
            enc = value.replace(old, new).encode("utf-8")
            out += b"\x8c" + bytes([len(enc)]) + enc if len(enc) < 256 else b"X" + len(enc).to_bytes(4, "little") + enc
            continue
        out += data[pos:end]
    return bytes(out)


@pytest.mark.parametrize("version", ["v1_1", "v2"])
def test_numpy_1_module_names_are_accepted(tmp_path, version):
    raw = _raw(version)
    assert b"numpy._core" in raw
    old = _rename_strings(raw, "numpy._core", "numpy.core")
    assert b"numpy._core" not in old and b"numpy.core.multiarray" in old
    a = load_metric_cache(_write(tmp_path, raw, "a" * 16), cache_dir=False)
    b = load_metric_cache(_write(tmp_path, old, "b" * 16), cache_dir=False)
    np.testing.assert_array_equal(a.ep_reference, b.ep_reference)
    assert [x.to_dict() for x in a.agents] == [x.to_dict() for x in b.agents]


# --------------------------------------------------------------------------------------------- bad input
def test_truncated_lzma(tmp_path):
    raw = _pickle("v2").read_bytes()
    p = tmp_path / "cut" / "unknown" / "0000000000000000" / "metric_cache.pkl"
    p.parent.mkdir(parents=True)
    p.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(MetricCacheError, match=rf"^{p}: .*truncated") as info:
        load_metric_cache(p, cache_dir=False)
    assert "\n" not in str(info.value)


def test_missing_field(tmp_path):
    data = _raw("v2").replace(b"_tire_steering_angle", b"_tire_steering_anglX")
    p = _write(tmp_path, data)
    with pytest.raises(MetricCacheError, match=rf"^{p}: missing field ego_state\._tire_steering_angle"):
        load_metric_cache(p, cache_dir=False)


def test_unknown_version(tmp_path):
    data = _raw("v2").replace(b"\x8c\x08log_name", b"\x8c\x08log_namX")
    p = _write(tmp_path, data)
    with pytest.raises(MetricCacheError, match=rf"^{p}: unknown MetricCache version: 16 fields .* missing \['log_name'\]"):
        load_metric_cache(p, cache_dir=False)


def test_not_a_metric_cache(tmp_path):
    p = _write(tmp_path, pickle.dumps({"a": 1}))
    with pytest.raises(MetricCacheError, match=rf"^{p}: not a NAVSIM MetricCache \(the pickle holds a dict\)"):
        load_metric_cache(p, cache_dir=False)
    garbage = _write(tmp_path, b"hello, not a pickle", name="1" * 16, compress=False)
    with pytest.raises(MetricCacheError, match=rf"^{garbage}: not a valid lzma file"):
        load_metric_cache(garbage, cache_dir=False)


def test_empty_folder_and_missing_path(tmp_path):
    with pytest.raises(MetricCacheError, match=rf"^{tmp_path}: no metric caches \(\*\.pkl\) in this folder"):
        load_metric_caches(tmp_path)
    with pytest.raises(MetricCacheError, match=r"nowhere\.pkl: no such file or folder"):
        load_metric_caches(tmp_path / "nowhere.pkl")
    bad_csv = tmp_path / "x.csv"
    bad_csv.write_text("path\na.pkl\n")
    with pytest.raises(MetricCacheError, match="expected the header 'file_name'"):
        load_metric_caches(bad_csv)


def test_folder_with_some_bad_files_loads_the_rest(tmp_path):
    for r in EXPECTED["caches"][:3]:
        dst = tmp_path / r["files"]["v2"]
        dst.parent.mkdir(parents=True)
        shutil.copy(DATA / r["files"]["v2"], dst)
    raw = _pickle("v2").read_bytes()
    (tmp_path / "v2" / "cut.pkl").write_bytes(raw[:1000])
    (tmp_path / "v2" / "junk.pkl").write_bytes(b"junk")
    with pytest.warns(UserWarning, match=r"skipped 2 of 5 metric caches that could not be read; first: .*\.pkl: ") as rec:
        scenes = load_metric_caches(tmp_path, cache_dir=False)
    assert len([w for w in rec if "skipped" in str(w.message)]) == 1
    assert sorted(s.scene_id for s in scenes) == sorted(r["token"] for r in EXPECTED["caches"][:3])
    with pytest.raises(MetricCacheError, match=r"cut\.pkl: "):
        load_metric_caches(tmp_path, cache_dir=False, on_error="raise")


# --------------------------------------------------------------------------------------------- the on-disk store
def test_second_load_comes_from_the_store(tmp_path, monkeypatch):
    store = tmp_path / "store"
    paths = [_pickle("v2", r) for r in EXPECTED["caches"][:4]] + [_pickle("v1_1", REC_CR)]
    first = load_metric_caches(paths, cache_dir=store)
    assert len(list(store.glob("*.scene"))) == 5

    def refuse(*args, **kwargs):
        raise AssertionError("the second load must not unpickle")

    monkeypatch.setattr(navsim_loader, "decode", refuse)
    second = load_metric_caches(paths, cache_dir=store)
    assert [s.to_dict() for s in second] == [s.to_dict() for s in first]
    plans = np.array([p["poses"] for p in REC_CR["plans"]])
    a, b = rtw_drive.score(first[-1], plans), rtw_drive.score(second[-1], plans)
    for k in ("pdms", "ep", "nc", "ttc"):
        np.testing.assert_array_equal(a[k], b[k])
    # the environment variable picks the default folder; a damaged entry is rebuilt
    monkeypatch.undo()
    monkeypatch.setenv("RTW_DRIVE_CACHE_DIR", str(tmp_path / "env"))
    load_metric_cache(paths[0])
    (entry,) = (tmp_path / "env").glob("*.scene")
    entry.write_bytes(b"damaged")
    again = load_metric_cache(paths[0])
    assert again.to_dict() == first[0].to_dict()


def test_driving_env_on_imported_scenes(v2_scenes):
    scenes = v2_scenes[:3]
    env = rtw_drive.DrivingEnv(scenes=scenes)
    assert list(env.query_seeds) == [0, 1, 2]
    obs, info = env.reset(seed=1)
    assert env.scene is scenes[1] and np.all(np.isfinite(obs))
    plan = np.asarray(info["human_plan"], dtype=np.float64)
    _, _, terminated, _, info = env.step(plan.reshape(env.action_space.shape))
    assert terminated
    want = rtw_drive.score(scenes[1], plan[None])
    for key in ("pdms", "epdms", "ep", "hc"):
        assert info["metrics"][key] == pytest.approx(float(want[key][0]), abs=1e-9)
    venv = rtw_drive.DrivingVecEnv(num_envs=2, scenes=scenes)
    assert venv.reset().shape[0] == 2
    venv.close()
