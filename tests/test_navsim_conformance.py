"""NAVSIM conformance on NAVSIM's own metric caches: ``rtw_drive.score`` on the imported scenes (all 64 of the
fixture, 768 plans) against the values NAVSIM's released ``pdm_score`` gave them, and ``rtw_drive.navsim_pdm_score``
(NAVSIM's columns, human filter on and off) on the same plans. This file checks the v1.1 caches;
test_navsim_conformance_v2.py runs the same tests on the v2 caches."""

from __future__ import annotations

import numpy as np
import pytest
import rtw_drive
from navsim_expected import DATA, MIN_AGREEMENT, agreement, expected, plans_of
from rtw_drive.scenes.navsim import NavsimScorer, load_metric_caches, pdm_score

EXPECTED = expected()
RECORDS = EXPECTED["caches"]


VERSION = "v1_1"


def import_scenes(version: str, tmp_path_factory) -> tuple[str, list]:
    scenes = load_metric_caches(DATA / EXPECTED["metadata_csv"][version], cache_dir=tmp_path_factory.mktemp("store"))
    by_token = {s.scene_id: s for s in scenes}
    return version, [by_token[r["token"]] for r in RECORDS]


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    return import_scenes(VERSION, tmp_path_factory)


def test_score_agrees_with_navsim(imported):
    version, scenes = imported
    assert all(s.metadata["version"] == version for s in scenes)
    results = [rtw_drive.score(s, plans_of(r)) for s, r in zip(scenes, RECORDS, strict=True)]
    table = agreement(version, RECORDS, results)
    for key, (ok, n, misses) in table.items():
        assert n == 768
        assert ok / n >= MIN_AGREEMENT, f"{version} {key}: {ok}/{n} plans agree; first misses {misses}"


def test_navsim_pdm_score_columns(imported):
    version, scenes = imported
    scorer = NavsimScorer(scenes)
    assert scorer.version == version
    tokens = [r["token"] for r in RECORDS for _ in r["plans"]]
    plans = np.concatenate([plans_of(r) for r in RECORDS])
    flat = [p[version] for r in RECORDS for p in r["plans"]]
    out = rtw_drive.navsim_pdm_score(scorer, plans, tokens)
    assert list(out["token"]) == tokens
    if version == "v1_1":
        names = {k: v for k, v in EXPECTED["v1_1_keys"].items() if k != "ddc"}
        cases = [(out, names, lambda e, k: e[k], "pdms")]
    else:
        off = NavsimScorer(scenes, human_filter=False)(plans, tokens)
        names = EXPECTED["v2_keys"]
        cases = [
            (out, names, lambda e, k: e["filtered"][k], "epdms_human_filter_ec_dropped"),
            (off, names, lambda e, k: e[k], "epdms_ec_dropped"),
        ]
        prod = out["no_at_fault_collisions"] * out["drivable_area_compliance"]
        prod = prod * out["driving_direction_compliance"] * out["traffic_light_compliance"]
        np.testing.assert_array_equal(out["multiplicative_metrics_prod"], prod)
    for res, cols, want_of, score_key in cases:
        for key, column in cols.items():
            want = np.array([want_of(e, key) for e in flat])
            tol = 1e-6 if key in ("ep", "pdms") else 0.0
            share = np.mean(np.abs(res[column] - want) <= tol)
            assert share >= 0.995, f"{version} {column}: {share:.4f} of plans agree"
        want = np.array([e[score_key] for e in flat])
        assert np.mean(np.abs(res["score"] - want) <= 1e-6) >= 0.995


def test_drop_in_accepts_paths_mappings_and_repeats(imported, monkeypatch):
    version, _ = imported
    rec = RECORDS[5]
    group = np.repeat(plans_of(rec)[:1], 4, axis=0)  # a GRPO group: one token, repeated
    path = DATA / rec["files"][version]
    loads = []
    monkeypatch.setattr(pdm_score, "load_metric_caches", lambda *a, **k: loads.append(a) or load_metric_caches(*a, **k))
    a = rtw_drive.navsim_pdm_score(path, group, [rec["token"]] * 4, cache_dir=False)
    b = rtw_drive.navsim_pdm_score(path, {rec["token"]: group}, cache_dir=False)
    assert len(loads) == 1, "the second call must reuse the scenes the first one loaded"
    for col in a:
        if col != "token":
            assert np.all(a[col] == a[col][0]) and np.array_equal(a[col], b[col])
    want = rec["plans"][0][version]["pdms" if version == "v1_1" else "epdms_human_filter_ec_dropped"]
    assert abs(a["score"][0] - want) <= 1e-6
    with pytest.raises(KeyError, match=r"unknown token\(s\), e\.g\. 'nope'"):
        rtw_drive.navsim_pdm_score(path, group[:1], ["nope"], cache_dir=False)
    with pytest.raises(ValueError, match=r"trajectories must have shape \(N, 8, 3\)"):
        rtw_drive.navsim_pdm_score(path, group[:, :4], [rec["token"]] * 4, cache_dir=False)
    with pytest.raises(ValueError, match=r"tokens: expected 4 tokens"):
        rtw_drive.navsim_pdm_score(path, group, [rec["token"]], cache_dir=False)
