"""NAVSIM conformance of the per-plan reference scorer (``rtw_drive.scoring.reference``) on NAVSIM's own metric
caches: the imported scenes' stored PDM-Closed trajectory is EP's reference (no PDM-Closed run). The reference is
slow (about 2 s per scene), so it scores a fixed subset of the fixture: v1.1 every 16th scene (48 plans), v2 every
3rd scene from the second on, 17 scenes (204 plans, the fewest that can show 99.5 % with the one plan where EP is
known to differ, which this subset includes; see docs/navsim.md)."""

from __future__ import annotations

import pytest
from navsim_expected import DATA, MIN_AGREEMENT, agreement, expected, plans_of
from rtw_drive.scenes.navsim import load_metric_caches
from rtw_drive.scoring.reference import reference_score_batch

RECORDS = expected()["caches"]
SUBSETS = {"v1_1": RECORDS[::16], "v2": RECORDS[1 : 1 + 3 * 17 : 3]}


@pytest.mark.slow
@pytest.mark.parametrize("version", ["v1_1", "v2"])
def test_reference_scorer_agrees_with_navsim(version):
    records = SUBSETS[version]
    scenes = load_metric_caches([DATA / r["files"][version] for r in records], cache_dir=False)
    results = []
    for scene, rec in zip(scenes, records, strict=True):
        rows = reference_score_batch(scene, plans_of(rec))
        results.append({k: [row[k] for row in rows] for k in rows[0]})
    table = agreement(version, records, results)
    for key, (ok, n, misses) in table.items():
        assert n == 12 * len(records)
        assert ok / n >= MIN_AGREEMENT, f"{version} {key}: {ok}/{n} plans agree; first misses {misses}"
